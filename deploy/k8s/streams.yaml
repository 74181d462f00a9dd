# Streams: clouds put on boxgrasp/<robot>/cloud, plans on boxgrasp/<robot>/pregrasps. One
# Deployment per robot group (a key-expression chunk of robot names, disjoint between groups):
# add a group by copying one and changing its name and BOXGRASP_ZENOH_ROBOTS.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: boxgrasp-streams-arm
  labels: {app.kubernetes.io/name: boxgrasp, app.kubernetes.io/part-of: boxgrasp,
           boxgrasp/robots: arm}
spec:
  # One replica per group: every replica whose robots match plans every cloud of them (a
  # stream is not a query; nothing picks one replica), so a group scales by splitting it.
  replicas: 1
  strategy: {type: Recreate}  # never two planning the same robots during a rollout
  selector:
    matchLabels: {app.kubernetes.io/name: boxgrasp, boxgrasp/role: streams,
                  boxgrasp/robots: arm}
  template:
    metadata:
      labels: {app.kubernetes.io/name: boxgrasp, app.kubernetes.io/part-of: boxgrasp,
               boxgrasp/role: streams, boxgrasp/robots: arm}
    spec:
      terminationGracePeriodSeconds: 45
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      containers:
        - name: boxgrasp
          image: boxgrasp
          env:
            - {name: BOXGRASP_PORT, value: "8000"}
            - {name: BOXGRASP_QUEUE_DEPTH, value: "2"}
            - {name: BOXGRASP_ZENOH_MODE, value: client}
            - {name: BOXGRASP_ZENOH_CONNECT, value: '["tcp/boxgrasp-router:7447"]'}
            - {name: BOXGRASP_ZENOH_SCOUTING, value: "false"}
            - {name: BOXGRASP_ZENOH_ROBOTS, value: "arm-$*"}
            - {name: BOXGRASP_LOG_LEVEL, value: info}
          ports:
            - {name: http, containerPort: 8000, protocol: TCP}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 3
          startupProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            failureThreshold: 60
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: shm, mountPath: /dev/shm}
      volumes:
        - name: shm
          emptyDir: {medium: Memory, sizeLimit: 512Mi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: boxgrasp-streams-cam
  labels: {app.kubernetes.io/name: boxgrasp, app.kubernetes.io/part-of: boxgrasp,
           boxgrasp/robots: cam}
spec:
  # One replica per group: every replica whose robots match plans every cloud of them (a
  # stream is not a query; nothing picks one replica), so a group scales by splitting it.
  replicas: 1
  strategy: {type: Recreate}  # never two planning the same robots during a rollout
  selector:
    matchLabels: {app.kubernetes.io/name: boxgrasp, boxgrasp/role: streams,
                  boxgrasp/robots: cam}
  template:
    metadata:
      labels: {app.kubernetes.io/name: boxgrasp, app.kubernetes.io/part-of: boxgrasp,
               boxgrasp/role: streams, boxgrasp/robots: cam}
    spec:
      terminationGracePeriodSeconds: 45
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      containers:
        - name: boxgrasp
          image: boxgrasp
          env:
            - {name: BOXGRASP_PORT, value: "8000"}
            - {name: BOXGRASP_QUEUE_DEPTH, value: "2"}
            - {name: BOXGRASP_ZENOH_MODE, value: client}
            - {name: BOXGRASP_ZENOH_CONNECT, value: '["tcp/boxgrasp-router:7447"]'}
            - {name: BOXGRASP_ZENOH_SCOUTING, value: "false"}
            - {name: BOXGRASP_ZENOH_ROBOTS, value: "cam-$*"}
            - {name: BOXGRASP_LOG_LEVEL, value: info}
          ports:
            - {name: http, containerPort: 8000, protocol: TCP}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 3
          startupProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            failureThreshold: 60
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: shm, mountPath: /dev/shm}
      volumes:
        - name: shm
          emptyDir: {medium: Memory, sizeLimit: 512Mi}
