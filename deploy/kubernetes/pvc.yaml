# The data directory (/data): workpiece library and calibration history. It must outlive
# the pod; one cell's instance owns it (ReadWriteOnce, hence strategy Recreate in
# deployment.yaml). Small: sample clouds and JSON records — size for your workpiece library.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: grindvis-data
  labels:
    app.kubernetes.io/name: grindvis
    app.kubernetes.io/component: vision
spec:
  accessModes: ["ReadWriteOnce"]
  # storageClassName: local-path    # default class when omitted; the store fsyncs every
  #                                   record, so prefer a local or block-backed class
  resources:
    requests:
      storage: 5Gi
