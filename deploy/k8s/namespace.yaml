# Everything etmapg runs lives in this namespace. Its pods meet the "restricted" Pod Security
# Standard (non-root, no privilege escalation, no capabilities, RuntimeDefault seccomp), and the
# namespace enforces it.
apiVersion: v1
kind: Namespace
metadata:
  name: etmapg
  labels:
    app.kubernetes.io/part-of: etmapg
    pod-security.kubernetes.io/enforce: restricted
