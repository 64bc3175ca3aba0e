# The shared token of the learner, the actors and the etmapg CLI (env ETMAPG_TOKEN).
#
# A template, deliberately left out of kustomization.yaml so that no cluster runs with the
# placeholder: until the Secret exists the pods wait (CreateContainerConfigError) instead of
# serving with a known token. Create it once with a random value:
#
#   kubectl create namespace etmapg
#   kubectl -n etmapg create secret generic etmapg-token \
#     --from-literal=ETMAPG_TOKEN="$(od -An -tx1 -N32 /dev/urandom | tr -d ' \n')"
#
# or replace the value below and `kubectl apply -f deploy/k8s/secret.yaml`.
apiVersion: v1
kind: Secret
metadata:
  name: etmapg-token
  namespace: etmapg
  labels:
    app.kubernetes.io/part-of: etmapg
type: Opaque
stringData:
  ETMAPG_TOKEN: replace-with-a-long-random-secret
