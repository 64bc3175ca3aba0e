# The rollout actors: stateless, as many as the cluster's cores allow. Scale with
#   kubectl -n etmapg scale deployment/actor --replicas=N
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  namespace: etmapg
  labels:
    app.kubernetes.io/name: actor
    app.kubernetes.io/part-of: etmapg
spec:
  replicas: 4
  selector:
    matchLabels:
      app.kubernetes.io/name: actor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: actor
        app.kubernetes.io/part-of: etmapg
    spec:
      terminationGracePeriodSeconds: 20
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: actor
          image: etmapg-actor:local
          imagePullPolicy: IfNotPresent
          # $(POD_NAME) is expanded by Kubernetes: each actor registers under its pod's name.
          args: ["--learner", "http://learner:50051", "--envs", "4", "--name", "$(POD_NAME)"]
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: ETMAPG_TOKEN
              valueFrom:
                secretKeyRef:
                  name: etmapg-token
                  key: ETMAPG_TOKEN
          resources:
            requests:
              cpu: "1"
              memory: 256Mi
            limits:
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir: {}
