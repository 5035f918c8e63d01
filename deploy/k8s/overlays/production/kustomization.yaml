# An example overlay for a production cluster: a pinned image from your registry, a bearer
# token, autoscaling on in-flight requests as well as CPU (through prometheus-adapter, see
# prometheus-adapter-values.yaml), and a ServiceMonitor for the Prometheus Operator.
#   kubectl apply -k deploy/k8s/overlays/production
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
  - servicemonitor.yaml
images:
  - name: scenecast
    # Replace with your registry and the digest `docker push` printed.
    newName: registry.example.com/scenecast
    digest: sha256:0000000000000000000000000000000000000000000000000000000000000000
patches:
  - path: deployment-token.yaml
  - path: hpa-in-flight.yaml
