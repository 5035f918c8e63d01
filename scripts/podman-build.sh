#!/usr/bin/env bash
# Builds the root Dockerfile with Debian's podman on a machine without a registry or Docker
# engine (this project's machines), then serves /readyz from the built image's files in a
# chroot, since podman cannot run containers here. Needs root. Not part of CI (slow).
#   scripts/podman-build.sh [WORKDIR]     (default /work/images)
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/work/images}
P="podman --storage-driver=vfs"
command -v podman >/dev/null && command -v debootstrap >/dev/null || apt-get install -y podman debootstrap
mkdir -p "$W"
if ! $P image exists localhost/debian-slim; then
  rm -rf "$W/rootfs"
  debootstrap --variant=minbase bookworm "$W/rootfs" http://deb.debian.org/debian
  rm -rf "$W"/rootfs/var/cache/apt/archives/*.deb "$W"/rootfs/var/lib/apt/lists/* \
         "$W"/rootfs/usr/share/doc "$W"/rootfs/usr/share/man "$W"/rootfs/usr/share/locale
  tar -C "$W/rootfs" -c . | $P import - localhost/debian-slim
fi
if ! $P image exists localhost/scenecast-build; then
  # The runtime base plus gcc (tract-linalg assembles its kernels) and this machine's Rust
  # toolchain and CA certificates (egress here is TLS-intercepted).
  rm -rf "$W/build-rootfs"
  debootstrap --variant=minbase bookworm "$W/build-rootfs" http://deb.debian.org/debian
  chroot "$W/build-rootfs" sh -c 'apt-get update -qq && apt-get install -y -qq gcc libc6-dev ca-certificates'
  cp /usr/local/share/ca-certificates/*.crt "$W/build-rootfs/usr/local/share/ca-certificates/" 2>/dev/null || true
  chroot "$W/build-rootfs" update-ca-certificates
  T=$(rustc --print sysroot)
  mkdir -p "$W/build-rootfs/usr/local/rust"
  cp -a "$T/bin" "$T/lib" "$W/build-rootfs/usr/local/rust/"
  ln -sf /usr/local/rust/bin/cargo "$W/build-rootfs/usr/local/bin/cargo"
  ln -sf /usr/local/rust/bin/rustc "$W/build-rootfs/usr/local/bin/rustc"
  rm -rf "$W"/build-rootfs/var/cache/apt/archives/*.deb "$W"/build-rootfs/var/lib/apt/lists/*
  tar -C "$W/build-rootfs" -c . | $P import - localhost/scenecast-build
fi
$P build --format docker --isolation=chroot --build-arg BUILD_IMAGE=localhost/scenecast-build \
  --build-arg RUNTIME_IMAGE=localhost/debian-slim -t localhost/scenecast:latest .
$P images localhost/scenecast
# Serve from the image's files: mount, chroot, run as the image's user, probe /readyz.
M=$($P image mount localhost/scenecast:latest)
trap '$P image unmount localhost/scenecast:latest >/dev/null' EXIT
PORT=18080
chroot --userspec=10001:10001 "$M" env SCENECAST_MODELS=/opt/scenecast/models SCENECAST_PORT=$PORT \
  /usr/local/bin/scenecast serve --host 127.0.0.1 &
PID=$!
for _ in $(seq 1 100); do
  if chroot "$M" env SCENECAST_PORT=$PORT /usr/local/bin/scenecast healthcheck 2>/dev/null; then break; fi
  sleep 0.1
done
chroot "$M" env SCENECAST_PORT=$PORT /usr/local/bin/scenecast healthcheck && echo "image serves /readyz: ready"
# The viewer (its examples are built in) and a prediction, from the host.
curl -sf "http://127.0.0.1:$PORT/viewer" | grep -q '<title>scenecast viewer</title>' && echo "image serves /viewer"
curl -sf "http://127.0.0.1:$PORT/predict" -H 'content-type: application/json' -d @examples/request.json \
  | grep -q '"predictions"' && echo "image answers POST /predict"
kill -TERM $PID; wait $PID || true
