# scenecast on Kubernetes: the base every overlay starts from.
#   kubectl apply -k deploy/k8s/base        (or an overlay: deploy/k8s/overlays/production)
# docs/deploy.md explains the numbers (CPU, workers, probes, grace periods, autoscaling).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: scenecast
labels:
  - pairs:
      app.kubernetes.io/name: scenecast
      app.kubernetes.io/component: predictor
    includeSelectors: true
resources:
  - namespace.yaml
  - serviceaccount.yaml
  - deployment.yaml
  - service.yaml
  - poddisruptionbudget.yaml
  - horizontalpodautoscaler.yaml
  - networkpolicy.yaml
images:
  # The image the root Dockerfile builds (docs/container.md); overlays pin a registry and digest.
  - name: scenecast
    newTag: "0.1.0"
