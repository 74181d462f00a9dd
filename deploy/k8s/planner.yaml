# The replicas that answer queries: HTTP POST /plan behind the Service (any replica plans any
# request: nothing sticky) and zenoh queries through the router (a plain get on boxgrasp/plan is
# answered by one leader replica; the typed client spreads calls over all of them). They plan
# no streams (BOXGRASP_ZENOH_ROBOTS ""): streams.yaml has one Deployment per robot group.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: boxgrasp
  labels: {app.kubernetes.io/name: boxgrasp, app.kubernetes.io/part-of: boxgrasp}
spec:
  replicas: 3
  selector:
    matchLabels: {app.kubernetes.io/name: boxgrasp, boxgrasp/role: queries}
  template:
    metadata:
      labels: {app.kubernetes.io/name: boxgrasp, app.kubernetes.io/part-of: boxgrasp,
               boxgrasp/role: queries}
    spec:
      # Over the service's drain (shutdown_grace_s, 30 s): in-flight plans finish before SIGKILL.
      terminationGracePeriodSeconds: 45
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      containers:
        - name: boxgrasp
          image: boxgrasp
          # BOXGRASP_WORKERS is left out: the workers follow the CPU limit (cgroup quota).
          env:
            - {name: BOXGRASP_PORT, value: "8000"}
            - {name: BOXGRASP_QUEUE_DEPTH, value: "8"}
            - {name: BOXGRASP_ZENOH_MODE, value: client}
            - {name: BOXGRASP_ZENOH_CONNECT, value: '["tcp/boxgrasp-router:7447"]'}
            - {name: BOXGRASP_ZENOH_SCOUTING, value: "false"}
            - {name: BOXGRASP_ZENOH_ROBOTS, value: ""}
            - {name: BOXGRASP_LOG_LEVEL, value: info}
          ports:
            - {name: http, containerPort: 8000, protocol: TCP}
          readinessProbe:  # workers warm and the model loaded
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:  # the event loop answers
            httpGet: {path: /healthz, port: http}
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          startupProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            failureThreshold: 60
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          # Big clouds reach the workers through shared memory: a container's own /dev/shm is
          # 64 MB (the pool falls back to the pipe past it, slower).
          volumeMounts:
            - {name: shm, mountPath: /dev/shm}
      volumes:
        - name: shm
          emptyDir: {medium: Memory, sizeLimit: 512Mi}
---
apiVersion: v1
kind: Service
metadata:
  name: boxgrasp
  labels: {app.kubernetes.io/name: boxgrasp, app.kubernetes.io/part-of: boxgrasp}
spec:
  selector: {app.kubernetes.io/name: boxgrasp, boxgrasp/role: queries}
  ports:
    - {name: http, port: 8000, targetPort: http, protocol: TCP}
---
# On CPU: a plan keeps a worker's core busy, so CPU follows the load. With a Prometheus adapter,
# scale on boxgrasp_queue_depth instead (a Pods metric, target averageValue 2).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: boxgrasp
  labels: {app.kubernetes.io/name: boxgrasp, app.kubernetes.io/part-of: boxgrasp}
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: boxgrasp}
  minReplicas: 2
  maxReplicas: 12
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 120
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: boxgrasp
  labels: {app.kubernetes.io/name: boxgrasp, app.kubernetes.io/part-of: boxgrasp}
spec:
  minAvailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: boxgrasp, boxgrasp/role: queries}
