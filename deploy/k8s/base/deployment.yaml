apiVersion: apps/v1
kind: Deployment
metadata:
  name: scenecast
  annotations:
    # Policy findings (checkov) that do not apply, each with its reason:
    checkov.io/skip1: CKV_K8S_43=the base names the locally built image; overlays pin a digest (overlays/production)
    checkov.io/skip2: CKV_K8S_15=IfNotPresent is right for a digest-pinned image and for images loaded into the node by hand
spec:
  replicas: 2 # the HPA owns the count from here on; two so that one can drain
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  selector:
    matchLabels:
      app.kubernetes.io/name: scenecast
  template:
    metadata:
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      serviceAccountName: scenecast
      automountServiceAccountToken: false
      # preStop sleep (5 s) + SCENECAST_GRACE_MS (5 s) + 5 s margin: the kubelet's SIGKILL never
      # lands on a request still inside its 2 s deadline.
      terminationGracePeriodSeconds: 15
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001 # the Dockerfile's numeric uid
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: scenecast
      containers:
        - name: scenecast
          image: scenecast
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          env:
            - name: SCENECAST_HOST
              value: 0.0.0.0
            - name: SCENECAST_PORT
              value: "8080"
            - name: SCENECAST_LOG_JSON
              value: "true"
            # One sampling worker per core of the CPU limit (rounded up): the workers are the
            # compute, so more would only time-slice the same quota (docs/deploy.md).
            - name: SCENECAST_WORKERS
              valueFrom:
                resourceFieldRef:
                  containerName: scenecast
                  resource: limits.cpu
                  divisor: "1"
            - name: SCENECAST_DEADLINE_MS
              value: "2000"
            # In-flight requests end within their deadline; 5 s covers that and the last writes.
            - name: SCENECAST_GRACE_MS
              value: "5000"
          resources:
            # Requests equal limits (Guaranteed QoS): a predictor that is throttled or evicted
            # answers late, and a late answer is worth nothing to a 10 Hz planner. Memory: peak
            # RSS 167 MB with 32 16-target requests in flight (the admission cap); the compute
            # budget bounds what larger answers can hold (docs/deploy.md).
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 1Gi
          startupProbe:
            # Models load in the background; /readyz is 503 until they are in (tens of ms for
            # the bundled ones, longer for large custom models: up to 60 s allowed).
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 1
            failureThreshold: 60
          readinessProbe:
            # 503 while models load and from SIGTERM on (draining), so the endpoint leaves the
            # Service before the server stops accepting.
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            timeoutSeconds: 1
            failureThreshold: 2
          livenessProbe:
            # /healthz is answered by the HTTP runtime, not the sampling workers, so a saturated
            # pod stays alive (admission sheds its excess load with 503 instead).
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          lifecycle:
            preStop:
              # Endpoint removal reaches kube-proxy and load balancers a few seconds after the
              # pod turns Terminating; keep serving until then, then SIGTERM starts the drain.
              sleep:
                seconds: 5
          securityContext:
            allowPrivilegeEscalation: false
            privileged: false
            readOnlyRootFilesystem: true # the server writes nothing; models are in the image
            capabilities:
              drop: ["ALL"]
