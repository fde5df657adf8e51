# Optional: a namespace for the plant's grindvis instances (one Deployment per cell).
# Applied on its own, not through kustomization.yaml, so that deleting one cell
# (`kubectl delete -k overlays/cell-3`) never deletes the namespace with the other cells.
#
#   kubectl apply -f deploy/kubernetes/namespace.yaml
#
# No Pod Security Admission label is set: the pod itself meets "restricted", but the
# example scans volume is a hostPath, which "baseline" and "restricted" refuse. With the
# scans on a PersistentVolumeClaim instead, add
#   pod-security.kubernetes.io/enforce: restricted
apiVersion: v1
kind: Namespace
metadata:
  name: grindvis
  labels:
    app.kubernetes.io/part-of: grindvis
