# The learner: one pod with a stable name and its own volume for experiments and checkpoints
# (DIR/experiments/<id>/seed<k>/...), reached by the actors at http://learner:50051.
apiVersion: v1
kind: Service
metadata:
  name: learner
  namespace: etmapg
  labels:
    app.kubernetes.io/name: learner
    app.kubernetes.io/part-of: etmapg
spec:
  # Headless: the name resolves to the learner pod itself, which is what the StatefulSet's
  # serviceName needs, and gRPC's long-lived connections go straight to it. Only a ready pod
  # is published; actors retry with backoff until then.
  clusterIP: None
  selector:
    app.kubernetes.io/name: learner
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
    - name: metrics
      port: 9100
      targetPort: metrics
      protocol: TCP
      appProtocol: http
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: learner
  namespace: etmapg
  labels:
    app.kubernetes.io/name: learner
    app.kubernetes.io/part-of: etmapg
spec:
  # One learner: it owns the experiments' state; more replicas would split it.
  replicas: 1
  serviceName: learner
  selector:
    matchLabels:
      app.kubernetes.io/name: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: learner
        app.kubernetes.io/part-of: etmapg
    spec:
      # On SIGTERM the learner checkpoints before it exits.
      terminationGracePeriodSeconds: 60
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # The claim's files belong to the image's user.
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: learner
          image: etmapg-learner:local
          imagePullPolicy: IfNotPresent
          args: ["--listen", "0.0.0.0:50051", "--data", "/data", "--metrics-listen", "0.0.0.0:9100"]
          env:
            - name: ETMAPG_TOKEN
              valueFrom:
                secretKeyRef:
                  name: etmapg-token
                  key: ETMAPG_TOKEN
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            # Prometheus text on GET /metrics (read-only, no token).
            - name: metrics
              containerPort: 9100
              protocol: TCP
          # No shell in the image: the learner binary asks grpc.health.v1 itself, with the
          # token from its environment.
          startupProbe:
            exec:
              command: ["/learner", "--health", "http://127.0.0.1:50051"]
            periodSeconds: 5
            timeoutSeconds: 5
            failureThreshold: 24
          readinessProbe:
            exec:
              command: ["/learner", "--health", "http://127.0.0.1:50051"]
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          livenessProbe:
            exec:
              command: ["/learner", "--health", "http://127.0.0.1:50051"]
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: learner
          app.kubernetes.io/part-of: etmapg
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
