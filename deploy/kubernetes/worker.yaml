# The workers: `cellplace worker`, one worker process per pod (one job at a time), taking
# jobs from procrastinate's queue in PostgreSQL (service/queue/). KEDA (keda.yaml) sets the
# number of pods from the queue's depth;
# the Deployment names no replicas, so that `kubectl apply` does not undo KEDA's count.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: cellplace-worker
  labels:
    app.kubernetes.io/name: cellplace
    app.kubernetes.io/component: worker
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: cellplace
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: cellplace
        app.kubernetes.io/component: worker
    spec:
      automountServiceAccountToken: false
      # SIGTERM (a scale-down, a rollout, a drain): the worker fetches nothing more and lets its
      # job run on for DEFAULT_DRAIN_S = 10 s (service/worker.py); a job done by then is stored,
      # one still running is given back at the engine's next iteration (Store.release: queued
      # again, the attempt not counted; procrastinate retries it at once, on another pod).
      # `cellplace worker`'s supervisor SIGKILLs a worker still alive after drain + 5 = 15 s
      # (Supervisor.stop) and hands its job back itself. 30 s covers the 15 s and those writes on
      # a slow database (CELLPLACE_DATABASE_TIMEOUT_S, 5 s), so Kubernetes' own SIGKILL never
      # comes first; a pod lost outright (its node died) stops beating its heartbeat, and a
      # recovery sweep of another pod queues its job again after CELLPLACE_QUEUE_STALLED_AFTER_S.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: worker
          image: cellplace
          args: ["worker"]
          env:
            - name: CELLPLACE_DATABASE_URL
              valueFrom:
                secretKeyRef:
                  name: cellplace
                  key: CELLPLACE_DATABASE_URL
            # Said, not left to 'auto': a database URL that is not PostgreSQL fails at start.
            - name: CELLPLACE_QUEUE
              value: procrastinate
            # In a pod of its own the worker has no API beside it to yield the CPU to.
            - name: CELLPLACE_WORKER_NICE
              value: "0"
          # No HTTP port, so no probes: a worker that dies exits and is restarted; one whose job
          # hangs is killed by its supervisor at CELLPLACE_JOB_TIME_LIMIT_S + 30 s.
          # One solve: one core (the engine runs single-threaded BLAS), and the memory of the
          # job's robot, part mesh and path.
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              memory: 3Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
            # Not read-only: numba's cache directory must be writable to be used (see api.yaml).
            readOnlyRootFilesystem: false
---
# Node drains take worker pods one at a time, so the jobs handed back go to the others.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: cellplace-worker
  labels:
    app.kubernetes.io/name: cellplace
    app.kubernetes.io/component: worker
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: cellplace
      app.kubernetes.io/component: worker
