# kubectl apply -k deploy/k8s/   (create the token Secret first: see secret.yaml)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: etmapg
resources:
  - namespace.yaml
  - learner.yaml
  - actors.yaml
  - networkpolicy.yaml
# To run images pushed to a registry instead of the locally loaded :local ones:
# images:
#   - name: etmapg-learner
#     newName: registry.example/etmapg-learner
#     newTag: "0.1.0"
#   - name: etmapg-actor
#     newName: registry.example/etmapg-actor
#     newTag: "0.1.0"
