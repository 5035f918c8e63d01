# Its own account without an API token: the service never talks to the Kubernetes API.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: scenecast
automountServiceAccountToken: false
