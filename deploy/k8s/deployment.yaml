# lps on Kubernetes (CPU). The bundle comes from a read-only volume (a PVC or an image-volume);
# readiness and liveness use the gRPC health protocol (Kubernetes >= 1.24 grpc probes):
# readiness flips only after warm-up, and to NOT_SERVING while draining on SIGTERM.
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
          args: ["serve", "--model", "/models/bundle", "--addr", "0.0.0.0:50051", "--metrics-addr", "0.0.0.0:9464", "--threads", "2", "--drain-delay-s", "5", "--drain-timeout-s", "30"]
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
          readinessProbe:
            grpc: {port: 50051, service: lps.v1.Steering}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            initialDelaySeconds: 60
            periodSeconds: 10
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: bundle, mountPath: /models/bundle, readOnly: true}
      volumes:
        - name: bundle
          persistentVolumeClaim: {claimName: lps-bundle, readOnly: true}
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
          args: ["serve", "--model", "/models/bundle", "--addr", "0.0.0.0:50051", "--metrics-addr", "0.0.0.0:9464", "--device", "cuda", "--precision", "bf16", "--max-batch-plans", "8192", "--drain-delay-s", "5", "--drain-timeout-s", "30"]
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
          readinessProbe:
            grpc: {port: 50051, service: lps.v1.Steering}
          resources:
            limits: {nvidia.com/gpu: 1, memory: 8Gi}
          volumeMounts:
            - {name: bundle, mountPath: /models/bundle, readOnly: true}
      volumes:
        - name: bundle
          persistentVolumeClaim: {claimName: lps-bundle, readOnly: true}
