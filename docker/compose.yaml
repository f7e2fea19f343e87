# docker compose -f docker/compose.yaml up --build
# then: curl http://127.0.0.1:8000/health
services:
  voxcast:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: voxcast:latest
    ports:
      - "8000:8000"
    environment:
      VOXCAST_DATA: /data
      VOXCAST_WORKERS: "4"
      VOXCAST_CACHE_BYTES: "2147483648"       # per worker
      VOXCAST_MAX_UPLOAD_BYTES: "67108864"
      VOXCAST_MAX_STRUCTURE_BYTES: "1073741824"
      VOXCAST_MAX_RESOLUTION: "2048"            # highest grid resolution a request may ask for
      VOXCAST_RENDER_PIXELS: "16777216"         # pixels rendered at once, per worker
      VOXCAST_MAX_AO_RAYS: "16777216"           # largest width x height x ao of one frame
      # VOXCAST_TOKEN: change-me              # uncomment to require Authorization: Bearer change-me
    volumes:
      - voxcast-data:/data
    restart: unless-stopped

volumes:
  voxcast-data:
