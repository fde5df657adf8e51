# In-cluster address of one cell's instance: grindvis.grindvis.svc:50051 (gRPC) and :9464
# (Prometheus text). Clients outside the cluster (the cell PC, the robot controller) need a
# NodePort or LoadBalancer (e.g. MetalLB) instead of ClusterIP — only with TLS configured
# (configmap.yaml), because the port then faces the plant network.
apiVersion: v1
kind: Service
metadata:
  name: grindvis
  labels:
    app.kubernetes.io/name: grindvis
    app.kubernetes.io/component: vision
  annotations:
    # For Prometheus' conventional `kubernetes-service-endpoints` scrape job. With the
    # Prometheus Operator use a ServiceMonitor selecting port `metrics` instead.
    prometheus.io/scrape: "true"
    prometheus.io/port: "9464"
    prometheus.io/path: /metrics
    prometheus.io/scheme: http
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: grindvis
    app.kubernetes.io/component: vision
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
      protocol: TCP
      appProtocol: http
