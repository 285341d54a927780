# The central learner: one replica with its run folder (config, metrics, checkpoints) on a
# persistent volume; a restarted pod resumes from the latest checkpoint.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: selftransfer-learner
  labels: {app.kubernetes.io/name: learner, app.kubernetes.io/part-of: selftransfer}
spec:
  serviceName: selftransfer-learner
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: learner}
  template:
    metadata:
      labels: {app.kubernetes.io/name: learner, app.kubernetes.io/part-of: selftransfer}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      containers:
        - name: learner
          image: selftransfer
          command: ["/bin/sh", "-c"]
          args:
            - >-
              out=/data/runs/cluster;
              if [ -f $out/config.toml ]; then set -- --resume; else set --; fi;
              exec selftransfer learner --listen 0.0.0.0:50052
              --advisor-addr selftransfer-advisor:50051 --admin-token-file /secrets/token
              --actor-token-file /secrets/actor-token
              --out $out "$@" --config /config/train.toml --env $SELFTRANSFER_ENV
              --method $SELFTRANSFER_METHOD --steps $SELFTRANSFER_STEPS
              --advisor-episodes $SELFTRANSFER_ADVISOR_EPISODES
          envFrom:
            - configMapRef: {name: selftransfer-config}
          ports:
            - {name: grpc, containerPort: 50052}
          readinessProbe:
            grpc: {port: 50052}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50052}
            initialDelaySeconds: 20
            periodSeconds: 10
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {memory: 16Gi}
          volumeMounts:
            - {name: runs, mountPath: /data/runs}
            - {name: config, mountPath: /config, readOnly: true}
            - {name: admin, mountPath: /secrets, readOnly: true}
      volumes:
        - name: config
          configMap:
            name: selftransfer-config
            items: [{key: train.toml, path: train.toml}]
        - name: admin
          secret: {secretName: selftransfer-admin}
  volumeClaimTemplates:
    - metadata:
        name: runs
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 20Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: selftransfer-learner
  labels: {app.kubernetes.io/name: learner, app.kubernetes.io/part-of: selftransfer}
spec:
  selector: {app.kubernetes.io/name: learner}
  ports:
    - {name: grpc, port: 50052, targetPort: grpc}
