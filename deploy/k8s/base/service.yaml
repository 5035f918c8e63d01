apiVersion: v1
kind: Service
metadata:
  name: scenecast
  annotations:
    # For a Prometheus that discovers services by annotation (no Prometheus Operator).
    prometheus.io/scrape: "true"
    prometheus.io/port: "8080"
    prometheus.io/path: /metrics
spec:
  type: ClusterIP
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
