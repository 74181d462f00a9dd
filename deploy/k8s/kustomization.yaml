# boxgrasp on Kubernetes: `kubectl apply -k deploy/k8s` (validated by tests/test_deploy.py).
# Build and push the image first (docker/build-offline.sh builds it without a registry) and
# set its name here.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: boxgrasp
resources:
  - namespace.yaml
  - router.yaml
  - planner.yaml
  - streams.yaml
images:
  - name: boxgrasp
    newName: boxgrasp
    newTag: "0.1.0"
