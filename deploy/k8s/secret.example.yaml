# The tokens of the state-changing calls: `token` for LoadAdvisor on the advisor (the learner
# sends it), `actor-token` for Register/SendTransitions/StreamWeights on the learner (the actors
# send it). Create them once, e.g.:
#   kubectl create secret generic selftransfer-admin --from-literal=token="$(openssl rand -hex 16)" \
#     --from-literal=actor-token="$(openssl rand -hex 16)"
# (this file shows the shape; it is not part of the kustomization, so no token is committed).
apiVersion: v1
kind: Secret
metadata:
  name: selftransfer-admin
type: Opaque
stringData:
  token: replace-me
  actor-token: replace-me-too
