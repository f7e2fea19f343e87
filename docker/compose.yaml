# Three stateless replicas behind nginx, sharing nothing but a MinIO bucket:
#   docker compose -f docker/compose.yaml up --build
#   curl http://127.0.0.1:8000/health
# Any replica answers any request; scale with --scale voxcast=N (then restart nginx,
# which resolves the replicas when it starts). See README, "Running several replicas".
x-s3: &s3
  AWS_ENDPOINT_URL: http://minio:9000
  AWS_ACCESS_KEY_ID: voxcast
  AWS_SECRET_ACCESS_KEY: change-me-please   # MinIO's root password below; use a scoped key in production
  AWS_DEFAULT_REGION: us-east-1

services:
  minio:
    image: minio/minio:latest
    command: server /data --console-address :9001
    environment:
      MINIO_ROOT_USER: voxcast
      MINIO_ROOT_PASSWORD: change-me-please
    volumes:
      - minio-data:/data
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  # Creates the bucket once; the service never creates buckets (that is the operator's call).
  minio-init:
    image: minio/mc:latest
    depends_on:
      minio:
        condition: service_healthy
    entrypoint: ["sh", "-c", "mc alias set local http://minio:9000 voxcast change-me-please && mc mb --ignore-existing local/voxcast"]

  voxcast:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: voxcast:latest
    deploy:
      replicas: 3
    depends_on:
      minio-init:
        condition: service_completed_successfully
    environment:
      <<: *s3
      VOXCAST_STORE: s3://voxcast/v1          # uploads, metadata and grids; /data keeps only uploads in progress
      VOXCAST_WORKERS: "1"                      # scale by replicas: each process has its own memory cache
      VOXCAST_CACHE_BYTES: "1073741824"         # per replica, see docker/k8s.yaml for the sizing
      VOXCAST_MAX_UPLOAD_BYTES: "67108864"
      VOXCAST_MAX_STRUCTURE_BYTES: "1073741824"
      VOXCAST_MAX_RESOLUTION: "2048"
      VOXCAST_RENDER_PIXELS: "16777216"
      VOXCAST_MAX_RAYS: "33554432"                # primary + shadow + AO + probe rays of one request
      # VOXCAST_TOKEN: change-me              # the same token on every replica
    restart: unless-stopped

  nginx:
    image: nginx:1.27
    depends_on:
      voxcast:
        condition: service_healthy
    ports:
      - "8000:8000"
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    restart: unless-stopped

volumes:
  minio-data:
