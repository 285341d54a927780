# The rollout-worker pool: `kubectl scale deployment/selftransfer-actor --replicas=N` (or the
# HorizontalPodAutoscaler in actor-hpa.yaml) sizes it. Workers are stateless: one that dies
# loses only its unfinished episodes, which the learner discards.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: selftransfer-actor
  labels: {app.kubernetes.io/name: actor, app.kubernetes.io/part-of: selftransfer}
spec:
  replicas: 3
  selector:
    matchLabels: {app.kubernetes.io/name: actor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: actor, app.kubernetes.io/part-of: selftransfer}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: actor
          image: selftransfer
          args:
            - actor
            - --learner=selftransfer-learner:50052
            - --advisor=selftransfer-advisor:50051
            - --envs=$(SELFTRANSFER_ACTOR_ENVS)
            - --name=$(POD_NAME)
            - --actor-token-file=/secrets/actor-token
          env:
            - name: POD_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          envFrom:
            - configMapRef: {name: selftransfer-config}
          resources:
            requests: {cpu: "1", memory: 512Mi}
            limits: {cpu: "1", memory: 2Gi}
          volumeMounts:
            - {name: secrets, mountPath: /secrets, readOnly: true}
      volumes:
        - name: secrets
          secret:
            secretName: selftransfer-admin
            items: [{key: actor-token, path: actor-token}]
