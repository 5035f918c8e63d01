# Only the HTTP port is reachable, and the service opens no connections of its own.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: scenecast
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: scenecast
  policyTypes: ["Ingress", "Egress"]
  ingress:
    - ports:
        - port: http
          protocol: TCP
  egress: []
