# Besides CPU, scale on requests in flight per pod (`scenecast_requests_in_flight`, served as a
# custom metric by prometheus-adapter with prometheus-adapter-values.yaml). CPU lags a burst by
# the metrics-server window; in-flight requests rise at once, and past one per worker (two per
# 2-core pod) they queue for a worker and latency grows with the queue (docs/deploy.md). The
# HPA takes the larger of the two proposals.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: scenecast
spec:
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 60
    - type: Pods
      pods:
        metric:
          name: scenecast_requests_in_flight
        target:
          type: AverageValue
          averageValue: "2"
