# Prometheus Operator: scrape every replica's /metrics (needs the operator's CRDs).
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: scenecast
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: scenecast
  endpoints:
    - port: http
      path: /metrics
      interval: 15s
