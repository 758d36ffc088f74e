# The migration step: `cellplace migrate` brings the store's schema to the image's version and
# exits. Run it before the new API and worker pods (they migrate on start too, one after the
# other under a PostgreSQL advisory lock, so a pod that starts first is safe, but this Job is
# the step to watch: `kubectl wait --for=condition=complete job/cellplace-migrate`).
# A Job's pod template cannot be changed in place: for a new image, delete the Job and apply
# again (or let ttlSecondsAfterFinished remove it; migrating twice is harmless).
apiVersion: batch/v1
kind: Job
metadata:
  name: cellplace-migrate
  labels:
    app.kubernetes.io/name: cellplace
    app.kubernetes.io/component: migrate
spec:
  backoffLimit: 6
  ttlSecondsAfterFinished: 3600
  template:
    metadata:
      labels:
        app.kubernetes.io/name: cellplace
        app.kubernetes.io/component: migrate
    spec:
      restartPolicy: OnFailure
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: migrate
          image: cellplace
          args: ["migrate"]
          env:
            - name: CELLPLACE_DATABASE_URL
              valueFrom:
                secretKeyRef:
                  name: cellplace
                  key: CELLPLACE_DATABASE_URL
            - name: CELLPLACE_QUEUE
              value: procrastinate
          resources:
            requests:
              cpu: 100m
              memory: 256Mi
            limits:
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
            readOnlyRootFilesystem: false
