# Pods here must meet the "restricted" Pod Security Standard, which the Deployment does.
apiVersion: v1
kind: Namespace
metadata:
  name: scenecast
  labels:
    pod-security.kubernetes.io/enforce: restricted
    pod-security.kubernetes.io/warn: restricted
