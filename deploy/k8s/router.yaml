# The zenoh router the robots and the replicas connect to (tcp/boxgrasp-router:7447). Its
# version is the one of the replicas' eclipse-zenoh (1.10.2): mixed 1.x versions interoperate,
# but one pinned version is one thing less to wonder about.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: boxgrasp-router
  labels: {app.kubernetes.io/name: boxgrasp-router, app.kubernetes.io/part-of: boxgrasp}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: boxgrasp-router}
  template:
    metadata:
      labels: {app.kubernetes.io/name: boxgrasp-router, app.kubernetes.io/part-of: boxgrasp}
    spec:
      containers:
        - name: zenohd
          image: eclipse/zenoh:1.10.2
          args: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
          ports:
            - {name: zenoh, containerPort: 7447, protocol: TCP}
          readinessProbe:
            tcpSocket: {port: zenoh}
            periodSeconds: 5
          livenessProbe:
            tcpSocket: {port: zenoh}
            periodSeconds: 10
          resources:
            requests: {cpu: 250m, memory: 128Mi}
            limits: {cpu: "1", memory: 512Mi}
---
apiVersion: v1
kind: Service
metadata:
  name: boxgrasp-router
  labels: {app.kubernetes.io/name: boxgrasp-router, app.kubernetes.io/part-of: boxgrasp}
spec:
  selector: {app.kubernetes.io/name: boxgrasp-router}
  ports:
    - {name: zenoh, port: 7447, targetPort: zenoh, protocol: TCP}
