# Values for the prometheus-adapter Helm chart (not a kustomize resource: the adapter runs in
# its own namespace). It serves the gauge scenecast_requests_in_flight, averaged over 1 min,
# as the per-pod custom metric that hpa-in-flight.yaml scales on.
#   helm install prometheus-adapter prometheus-community/prometheus-adapter -n monitoring \
#     -f deploy/k8s/overlays/production/prometheus-adapter-values.yaml
rules:
  default: false
  custom:
    - seriesQuery: 'scenecast_requests_in_flight{namespace!="",pod!=""}'
      resources:
        overrides:
          namespace: {resource: namespace}
          pod: {resource: pod}
      name:
        as: scenecast_requests_in_flight
      metricsQuery: 'avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])'
