# lps on Kubernetes (CPU). The bundle comes from a read-only volume (a PVC or an image-volume);
# readiness and liveness use the gRPC health protocol (Kubernetes >= 1.24 grpc probes):
# readiness flips only after warm-up, and to NOT_SERVING while draining on SIGTERM.
# Secure by default: the API serves TLS (Secret lps-tls: tls.crt, tls.key) and needs a robot
# bearer token (Secret lps-tokens: key `tokens`, one per line); /metrics needs the scraper's own
# token (Secret lps-metrics-token: key `token`, also given to the PodMonitor). The probes use
# the plaintext health-only port 50052, which answers grpc.health.v1 and nothing else.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: lps
  labels: {app: lps}
spec:
  replicas: 2
  selector:
    matchLabels: {app: lps}
  template:
    metadata:
      labels: {app: lps}
    spec:
      terminationGracePeriodSeconds: 45
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: lps
          image: lps:latest
          args: ["serve", "--model", "/models/bundle", "--addr", "0.0.0.0:50051", "--metrics-addr", "0.0.0.0:9464", "--health-addr", "0.0.0.0:50052", "--tls-cert", "/etc/lps/tls/tls.crt", "--tls-key", "/etc/lps/tls/tls.key", "--token-file", "/etc/lps/tokens/tokens", "--metrics-token-file", "/etc/lps/metrics-token/token", "--threads", "2", "--drain-delay-s", "5", "--drain-timeout-s", "30"]
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
            - {name: health, containerPort: 50052}
          readinessProbe:
            grpc: {port: 50052, service: lps.v1.Steering}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50052}
            initialDelaySeconds: 60
            periodSeconds: 10
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: bundle, mountPath: /models/bundle, readOnly: true}
            - {name: tls, mountPath: /etc/lps/tls, readOnly: true}
            - {name: tokens, mountPath: /etc/lps/tokens, readOnly: true}
            - {name: metrics-token, mountPath: /etc/lps/metrics-token, readOnly: true}
      volumes:
        - name: bundle
          persistentVolumeClaim: {claimName: lps-bundle, readOnly: true}
        - name: tls
          secret: {secretName: lps-tls}
        - name: tokens
          secret: {secretName: lps-tokens}
        - name: metrics-token
          secret: {secretName: lps-metrics-token}
---
# GPU variant: the same with a CUDA image (deploy/Dockerfile's CUDA build args) and a GPU.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: lps-gpu
  labels: {app: lps, accelerator: gpu}
spec:
  replicas: 1
  selector:
    matchLabels: {app: lps, accelerator: gpu}
  template:
    metadata:
      labels: {app: lps, accelerator: gpu}
    spec:
      terminationGracePeriodSeconds: 45
      containers:
        - name: lps
          image: lps:cuda
          args: ["serve", "--model", "/models/bundle", "--addr", "0.0.0.0:50051", "--metrics-addr", "0.0.0.0:9464", "--health-addr", "0.0.0.0:50052", "--tls-cert", "/etc/lps/tls/tls.crt", "--tls-key", "/etc/lps/tls/tls.key", "--token-file", "/etc/lps/tokens/tokens", "--metrics-token-file", "/etc/lps/metrics-token/token", "--device", "cuda", "--precision", "bf16", "--max-batch-plans", "8192", "--drain-delay-s", "5", "--drain-timeout-s", "30"]
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
            - {name: health, containerPort: 50052}
          readinessProbe:
            grpc: {port: 50052, service: lps.v1.Steering}
          resources:
            limits: {nvidia.com/gpu: 1, memory: 8Gi}
          volumeMounts:
            - {name: bundle, mountPath: /models/bundle, readOnly: true}
            - {name: tls, mountPath: /etc/lps/tls, readOnly: true}
            - {name: tokens, mountPath: /etc/lps/tokens, readOnly: true}
            - {name: metrics-token, mountPath: /etc/lps/metrics-token, readOnly: true}
      volumes:
        - name: bundle
          persistentVolumeClaim: {claimName: lps-bundle, readOnly: true}
        - name: tls
          secret: {secretName: lps-tls}
        - name: tokens
          secret: {secretName: lps-tokens}
        - name: metrics-token
          secret: {secretName: lps-metrics-token}
