# The admin token that LoadAdvisor (state-changing calls) requires. Create it once, e.g.:
#   kubectl create secret generic selftransfer-admin --from-literal=token="$(openssl rand -hex 16)"
# (this file shows the shape; it is not part of the kustomization, so no token is committed).
apiVersion: v1
kind: Secret
metadata:
  name: selftransfer-admin
type: Opaque
stringData:
  token: replace-me
