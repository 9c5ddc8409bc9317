# Headless Service: gRPC keeps long-lived HTTP/2 connections, so an L4 ClusterIP would pin each
# client to one pod. Clients resolve every pod (dns:///lps.NAMESPACE.svc.cluster.local:50051)
# and balance per request (grpc "round_robin"); or put an L7 gRPC-aware proxy (Envoy, a
# service mesh) in front instead.
apiVersion: v1
kind: Service
metadata:
  name: lps
  labels: {app: lps}
spec:
  clusterIP: None
  selector: {app: lps}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
    - {name: metrics, port: 9464, targetPort: metrics}
