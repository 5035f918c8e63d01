# Voluntary disruptions (node drains, upgrades) take one replica at a time; the others keep
# answering the planners while it drains (docs/deploy.md).
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: scenecast
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: scenecast
