# Base for one cell:  kubectl apply -f namespace.yaml && kubectl apply -k deploy/kubernetes
# Per-cell overlays on top of it: see README.md. namespace.yaml is deliberately not listed
# (deleting one cell must not delete the namespace the other cells live in).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: grindvis
resources:
  - configmap.yaml
  - pvc.yaml
  - deployment.yaml
  - service.yaml
