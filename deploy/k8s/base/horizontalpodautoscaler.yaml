# Scales on CPU: a prediction is pure computation on the pod's cores, so CPU utilisation is
# the load itself (docs/deploy.md). 60 % of the request leaves room for a 10 Hz burst while a
# new pod starts (it is ready in about a second: the models load in ~20 ms).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: scenecast
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: scenecast
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 60
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Percent
          value: 100
          periodSeconds: 15
    scaleDown:
      # Planners come and go with drives and replays; do not shed pods on a short lull.
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
