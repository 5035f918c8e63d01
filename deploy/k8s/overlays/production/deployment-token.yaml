# /predict and /model require `Authorization: Bearer <token>` (the Secret `scenecast-api`,
# key `token`, made beforehand: kubectl -n scenecast create secret generic scenecast-api
# --from-literal=token=...). Probes and /metrics stay open.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: scenecast
  annotations:
    checkov.io/skip3: CKV_K8S_35=the server reads its token from SCENECAST_API_TOKEN only; the variable is not logged or served
spec:
  template:
    spec:
      containers:
        - name: scenecast
          env:
            - name: SCENECAST_API_TOKEN
              valueFrom:
                secretKeyRef:
                  name: scenecast-api
                  key: token
