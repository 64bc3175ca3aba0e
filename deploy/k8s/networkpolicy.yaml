# Only pods of this namespace (the actors, or an etmapg CLI run as a pod here) may open
# connections to the learner. `kubectl port-forward` enters the pod through the kubelet, not the
# pod network, so with the usual network plugins it still works. Enforced where the cluster's
# network plugin implements NetworkPolicy.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: learner
  namespace: etmapg
  labels:
    app.kubernetes.io/part-of: etmapg
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: learner
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector: {}
      ports:
        - port: 50051
          protocol: TCP
        # The metrics endpoint, for a Prometheus running in this namespace.
        - port: 9100
          protocol: TCP
