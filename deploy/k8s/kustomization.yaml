# kubectl apply -k deploy/k8s   (after creating the admin token secret, see secret.example.yaml)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - advisor.yaml
  - learner.yaml
  - actor.yaml
  - actor-hpa.yaml
images:
  - name: selftransfer
    newName: selftransfer
    newTag: latest
