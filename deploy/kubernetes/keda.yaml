# KEDA scales the worker Deployment on the depth of procrastinate's queue, read from PostgreSQL.
apiVersion: keda.sh/v1alpha1
kind: TriggerAuthentication
metadata:
  name: cellplace-postgresql
  labels:
    app.kubernetes.io/name: cellplace
spec:
  secretTargetRef:
    - parameter: connection
      name: cellplace
      key: KEDA_POSTGRESQL_CONNECTION
---
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: cellplace-worker
  labels:
    app.kubernetes.io/name: cellplace
    app.kubernetes.io/component: worker
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: cellplace-worker
  pollingInterval: 10
  cooldownPeriod: 300
  # One warm worker: a job is fetched at once (NOTIFY), not after a pod start.
  # 0 also works (KEDA activates the Deployment at the first queued job).
  minReplicaCount: 1
  maxReplicaCount: 10
  advanced:
    horizontalPodAutoscalerConfig:
      behavior:
        # Scale down one pod a minute after five quiet minutes: the pod taken may be solving,
        # and gives its job back after 10 s (worker.yaml).
        scaleDown:
          stabilizationWindowSeconds: 300
          policies:
            - type: Pods
              value: 1
              periodSeconds: 60
  triggers:
    - type: postgresql
      authenticationRef:
        name: cellplace-postgresql
      metadata:
        # The queue's depth: procrastinate's jobs of our queue (service/queue/
        # procrastinate_queue.py, QUEUE_NAME) waiting (todo) or running (doing). Counting the
        # waiting alone would shrink the pool while its jobs run, and a pod scaled down mid-job
        # gives the job back. Finished queue jobs are deleted by the workers, so the count reads
        # an index of a small table. One worker process per pod solves one job at a time: one
        # pod per job, up to maxReplicaCount.
        query: "SELECT count(*) FROM procrastinate_jobs WHERE queue_name = 'cellplace' AND status IN ('todo', 'doing')"
        targetQueryValue: "1"
        activationTargetQueryValue: "0"
