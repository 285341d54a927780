# An example autoscaler for the actor pool: more workers while they are CPU-bound (the learner's
# rate limiter slows them when it is behind, which lowers their CPU and scales the pool down).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: selftransfer-actor
  labels: {app.kubernetes.io/name: actor, app.kubernetes.io/part-of: selftransfer}
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: selftransfer-actor}
  minReplicas: 1
  maxReplicas: 32
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
