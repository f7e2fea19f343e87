# voxcast on Kubernetes: stateless replicas over an S3-compatible bucket.
#   kubectl create secret generic voxcast-s3 \
#     --from-literal=AWS_ACCESS_KEY_ID=... --from-literal=AWS_SECRET_ACCESS_KEY=... \
#     --from-literal=AWS_DEFAULT_REGION=us-east-1 \
#     --from-literal=AWS_ENDPOINT_URL=https://s3.example.internal   # omit for AWS S3 itself
#   kubectl apply -f docker/k8s.yaml
# The bucket must exist; the image is docker/Dockerfile's (push it to your registry).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: voxcast
  labels: {app: voxcast}
spec:
  replicas: 3
  selector:
    matchLabels: {app: voxcast}
  strategy:
    type: RollingUpdate
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}
  template:
    metadata:
      labels: {app: voxcast}
    spec:
      terminationGracePeriodSeconds: 30
      containers:
        - name: voxcast
          image: voxcast:latest
          ports:
            - {name: http, containerPort: 8000}
          envFrom:
            - secretRef: {name: voxcast-s3}
          env:
            - {name: VOXCAST_STORE, value: "s3://voxcast/v1"}
            - {name: VOXCAST_WORKERS, value: "1"}             # scale by pods: one memory cache each
            - {name: VOXCAST_CACHE_BYTES, value: "1073741824"}  # 1 GiB, see resources below
            - {name: VOXCAST_RENDER_PIXELS, value: "4194304"}   # 4 Mi pixels in flight bounds a frame's working memory
            - {name: VOXCAST_MAX_STRUCTURE_BYTES, value: "268435456"}
            - {name: VOXCAST_MAX_RESOLUTION, value: "1024"}
          # Sized from docs/study.md's figures at 1024^3 (bunny, 3.5 M voxels): its grid is
          # 24 B a voxel (85 MB), its octree 36 MiB, its k3tree 1.2 MiB, a dense array 128 MiB
          # (so 256 MiB of VOXCAST_MAX_STRUCTURE_BYTES admits any structure of it). A replica is
          # ~210 MiB before any mesh (Python, NumPy, Numba's kernels). Request: that baseline,
          # the full 1 GiB cache and a few hundred MiB for frames and a voxelization in flight;
          # the limit leaves room for two heavy requests at once before the kernel kills it.
          resources:
            requests: {cpu: "1", memory: 1536Mi}
            limits: {cpu: "2", memory: 3Gi}
          volumeMounts:
            - {name: data, mountPath: /data}              # uploads in progress only
          # /health does not ask the store: its outage is every pod's (answered 503 with a
          # detail), and taking them all out of the Service would only turn that into refusals.
          readinessProbe:
            httpGet: {path: /health, port: http}
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          livenessProbe:
            httpGet: {path: /health, port: http}
            initialDelaySeconds: 30                      # an image without its Numba cache compiles first
            periodSeconds: 15
            timeoutSeconds: 5
            failureThreshold: 4
      volumes:
        - name: data
          emptyDir: {sizeLimit: 2Gi}                       # a few 64 MiB uploads streaming at once
---
apiVersion: v1
kind: Service
metadata:
  name: voxcast
  labels: {app: voxcast}
spec:
  selector: {app: voxcast}
  ports:
    - {name: http, port: 80, targetPort: http}
