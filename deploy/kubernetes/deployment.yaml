# grindvis for one grinding cell. One replica by design: the instance owns the cell's
# workpiece library and calibration history on a ReadWriteOnce volume, so an update stops
# the old pod (draining its RPCs) before the new one starts — strategy Recreate.
# More cells: one Deployment (own PVC, own ConfigMap) per cell — see README.md.
# Native gRPC probes need Kubernetes >= 1.24.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: grindvis
  labels:
    app.kubernetes.io/name: grindvis
    app.kubernetes.io/component: vision
spec:
  replicas: 1
  revisionHistoryLimit: 3
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: grindvis
      app.kubernetes.io/component: vision
  template:
    metadata:
      labels:
        app.kubernetes.io/name: grindvis
        app.kubernetes.io/component: vision
    spec:
      # SIGTERM drains in-flight RPCs (a 1.5M-point Detect is ~1 s on 2 cores); SIGKILL
      # only after this.
      terminationGracePeriodSeconds: 30
      automountServiceAccountToken: false
      # No docker-link style variables (GRINDVIS_PORT, GRINDVIS_SERVICE_HOST, …) from the
      # Service named `grindvis`: GRINDVIS_* is the service's own settings namespace.
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001                    # makes the data PVC writable for uid 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: grindvis
          image: registry.example.com/grindvis:0.1.0   # built from the repository's Dockerfile
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          env:
            # Explicit, although the image sets most of them: the environment beats
            # grindvis.toml, so these are the values in effect.
            - name: GRINDVIS_CONFIG
              value: /etc/grindvis/grindvis.toml
            - name: GRINDVIS_ROBOT
              value: /etc/grindvis/robot.toml
            - name: GRINDVIS_LISTEN
              value: "0.0.0.0:50051"          # the pod IP must be reachable; see TLS below
            - name: GRINDVIS_DATA_DIR
              value: /data
            - name: GRINDVIS_SCAN_DIR
              value: /scans
            - name: GRINDVIS_METRICS_LISTEN
              value: "0.0.0.0:9464"
            - name: GRINDVIS_LOG_FORMAT
              value: json
            - name: RUST_LOG
              value: info
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9464
              protocol: TCP
          # grpc.health.v1.Health, overall status (""): SERVING once the stores are open,
          # NOT_SERVING while draining. Kubernetes' gRPC probe speaks plaintext only: with
          # TLS configured replace all three by `tcpSocket: {port: grpc}`, or by an exec
          # probe `grindvis health --addr https://localhost:50051 --ca …` (with mutual TLS
          # it also needs a client certificate).
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 2
            failureThreshold: 30            # up to 60 s to open the stores
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 3                # health stays fast during Detects (p99 < 5 ms)
            failureThreshold: 3
          resources:
            # BENCHMARKS.md: ~570 MB measured with a 1 GiB model cache, a cached model and
            # a 1.5M-point scan in flight. The limit assumes model_cache_mb = 1024.
            # Detect uses every compute thread (~1 s per 1.5M-point scan on 2 cores).
            # No CPU limit: throttling would stall the health and small RPCs mid-Detect.
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            privileged: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /etc/grindvis
              readOnly: true
            - name: data
              mountPath: /data
            - name: scans
              mountPath: /scans
              readOnly: true
      volumes:
        # grindvis.toml and robot.toml, plus (uncomment) the TLS and token Secrets:
        #   kubectl -n grindvis create secret generic grindvis-tls \
        #     --from-file=tls.crt=server.pem --from-file=tls.key=server.key \
        #     --from-file=ca.crt=clients-ca.pem            # last one only for mutual TLS
        #   (or a cert-manager Certificate, which writes the same keys)
        #   kubectl -n grindvis create secret generic grindvis-tokens --from-file=tokens.toml
        # and set tls_cert / tls_key / tls_client_ca / tokens_file in configmap.yaml.
        - name: config
          projected:
            sources:
              - configMap:
                  name: grindvis-config
              # - secret:
              #     name: grindvis-tls
              #     items:
              #       - {key: tls.crt, path: tls/tls.crt}
              #       - {key: tls.key, path: tls/tls.key}
              #       - {key: ca.crt, path: tls/ca.crt}     # only for mutual TLS
              # - secret:
              #     name: grindvis-tokens
              #     items:
              #       - {key: tokens.toml, path: tokens.toml}
        - name: data
          persistentVolumeClaim:
            claimName: grindvis-data
        # The scanner's output, read-only (`path` clouds resolve here). Placeholder: a
        # directory on the node, which then has to be the cell's node (nodeSelector below).
        # Files must be readable by uid 10001 or group 10001.
        - name: scans
          hostPath:
            path: /srv/grindvis/scans
            type: Directory
        # Or an NFS export of the scanner PC (Pod Security "baseline"/"restricted" refuse
        # both inline kinds; use a PersistentVolume + PVC there):
        # - name: scans
        #   nfs:
        #     server: scanner-pc.cell-1.plant.example
        #     path: /export/scans
        #     readOnly: true
      # nodeSelector:
      #   grindvis.example.com/cell: cell-1
