# The HTTP API: `cellplace serve --api-only` (API processes only; the jobs are solved by the
# worker Deployment, worker.yaml), behind a ClusterIP Service, with a PodDisruptionBudget.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: cellplace-api
  labels:
    app.kubernetes.io/name: cellplace
    app.kubernetes.io/component: api
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: cellplace
      app.kubernetes.io/component: api
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: cellplace
        app.kubernetes.io/component: api
    spec:
      automountServiceAccountToken: false
      # SIGTERM: `cellplace serve` stops its API processes (uvicorn finishes the requests in
      # flight) and SIGKILLs what still runs after DEFAULT_DRAIN_S + 5 = 15 s
      # (service/supervisor.py, Supervisor.stop). With the 5 s preStop pause below, 20 s at
      # most; 30 s leaves room.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: api
          image: cellplace
          args: ["serve", "--api-only"]
          ports:
            - name: http
              containerPort: 8000
          env:
            - name: CELLPLACE_HOST
              value: "0.0.0.0"
            - name: CELLPLACE_PORT
              value: "8000"
            # Two API processes per pod serve the one port (status polls use more than one
            # core); each has its own document sandbox of CELLPLACE_PARSE_PROCESSES parsers.
            - name: CELLPLACE_API_PROCESSES
              value: "2"
            - name: CELLPLACE_DATABASE_URL
              valueFrom:
                secretKeyRef:
                  name: cellplace
                  key: CELLPLACE_DATABASE_URL
            - name: CELLPLACE_QUEUE
              value: procrastinate
            - name: CELLPLACE_API_KEYS
              valueFrom:
                secretKeyRef:
                  name: cellplace
                  key: CELLPLACE_API_KEYS
            - name: CELLPLACE_SHARE_SECRET
              valueFrom:
                secretKeyRef:
                  name: cellplace
                  key: CELLPLACE_SHARE_SECRET
          # The first answer comes after the store is opened and migrated (a few seconds).
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            timeoutSeconds: 3
            failureThreshold: 30
          # The process is up (answers even while every request thread is busy).
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          # The store answers (/readyz answers within 2 s whatever the database does; a 503
          # takes the pod out of the Service until the database is back).
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          lifecycle:
            # Keep serving while the endpoint is removed from the Service, then stop.
            preStop:
              exec:
                command: ["sleep", "5"]
          # Memory: each API process and each of its document parsers (a parse may take
          # CELLPLACE_PARSE_MEMORY_MB, 1024 MiB, beyond its imports). No CPU limit: throttling
          # would show as status-poll latency; the request is what the scheduler reserves.
          resources:
            requests:
              cpu: 500m
              memory: 1Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
            # Not read-only: numba uses its cache directory (in the image, owned by the
            # service's user) only where it can write, and compiles in every process otherwise.
            readOnlyRootFilesystem: false
---
apiVersion: v1
kind: Service
metadata:
  name: cellplace-api
  labels:
    app.kubernetes.io/name: cellplace
    app.kubernetes.io/component: api
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: cellplace
    app.kubernetes.io/component: api
  ports:
    - name: http
      port: 80
      targetPort: http
---
# At least one API pod through voluntary disruptions (node drains, cluster upgrades).
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: cellplace-api
  labels:
    app.kubernetes.io/name: cellplace
    app.kubernetes.io/component: api
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: cellplace
      app.kubernetes.io/component: api
