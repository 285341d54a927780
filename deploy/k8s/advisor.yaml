# The frozen-advisor service: stateless (the learner pushes each new advisor with LoadAdvisor),
# so it can run several replicas behind the Service. Probes use the standard gRPC health
# service (Kubernetes >= 1.24).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: selftransfer-advisor
  labels: {app.kubernetes.io/name: advisor, app.kubernetes.io/part-of: selftransfer}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: advisor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: advisor, app.kubernetes.io/part-of: selftransfer}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9090"}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      containers:
        - name: advisor
          image: selftransfer
          args:
            - advisor
            - --listen=0.0.0.0:50051
            - --env=$(SELFTRANSFER_ENV)
            - --admin-token-file=/secrets/token
            - --metrics-listen=0.0.0.0:9090
          envFrom:
            - configMapRef: {name: selftransfer-config}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9090}
          readinessProbe:
            grpc: {port: 50051}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            initialDelaySeconds: 10
            periodSeconds: 10
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: admin, mountPath: /secrets, readOnly: true}
      volumes:
        - name: admin
          secret:
            secretName: selftransfer-admin
            items: [{key: token, path: token}]
---
apiVersion: v1
kind: Service
metadata:
  name: selftransfer-advisor
  labels: {app.kubernetes.io/name: advisor, app.kubernetes.io/part-of: selftransfer}
spec:
  selector: {app.kubernetes.io/name: advisor}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
    - {name: metrics, port: 9090, targetPort: metrics}
