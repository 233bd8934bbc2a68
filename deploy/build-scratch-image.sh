#!/usr/bin/env bash
# Builds the `warl:local` image without any registry: the release binary built on this host,
# plus every shared library `ldd` lists and the dynamic loader, packed into an image
# `FROM scratch`. Use it where `docker pull` is impossible (deploy/Dockerfile needs
# rust:* and debian:* base images).
#
#   deploy/build-scratch-image.sh                 # cargo build --release -p warl, then docker build
#   WARL_BIN=/path/to/warl deploy/build-scratch-image.sh   # pack an existing binary, no cargo
#   WARL_IMAGE=warl:dev deploy/build-scratch-image.sh      # another tag (default warl:local)
#
# The image runs on any Docker host with the same CPU architecture; the libraries come from
# this host, so the binary's glibc requirement is always met. The image has no shell: its
# entrypoint is /warl, so `docker run --rm warl:local --help`.
set -euo pipefail
cd "$(dirname "$0")/.."
IMAGE=${WARL_IMAGE:-warl:local}

if [[ -z "${WARL_BIN:-}" ]]; then
    cargo build --release -p warl
    WARL_BIN=target/release/warl
fi
[[ -x "$WARL_BIN" ]] || { echo "build-scratch-image: $WARL_BIN is not an executable" >&2; exit 1; }

ctx=$(mktemp -d "${TMPDIR:-/tmp}/warl-image.XXXXXX")
trap 'rm -rf "$ctx"' EXIT
install -m 0755 "$WARL_BIN" "$ctx/warl"

# Every resolved library (`libx.so => /path (addr)`) and the loader (`/lib64/ld-linux... (addr)`),
# copied at its own path so the binary's PT_INTERP and the default search path both find them.
# `cp -L` dereferences symlinks (libc.so.6 -> libc-2.36.so on older distributions).
mapfile -t libs < <(ldd "$ctx/warl" | awk '
    $2 == "=>" && $3 ~ /^\// { print $3 }
    $1 ~ /^\// { print $1 }' | sort -u)
if ldd "$ctx/warl" | grep -q "not found"; then
    echo "build-scratch-image: unresolved libraries:" >&2
    ldd "$ctx/warl" | grep "not found" >&2
    exit 1
fi
for lib in "${libs[@]}"; do
    mkdir -p "$ctx/rootfs$(dirname "$lib")"
    cp -L "$lib" "$ctx/rootfs$lib"
done
# Name resolution of service names (`router`) goes through glibc NSS: with glibc >= 2.34 the
# files/dns modules are inside libc, and this file selects them. Docker bind-mounts
# /etc/hosts, /etc/resolv.conf and /etc/hostname into every container.
mkdir -p "$ctx/rootfs/etc" "$ctx/rootfs/tmp"
printf 'hosts: files dns\n' > "$ctx/rootfs/etc/nsswitch.conf"
printf 'root:x:0:0:root:/:/warl\n' > "$ctx/rootfs/etc/passwd"
chmod 1777 "$ctx/rootfs/tmp"

cat > "$ctx/Dockerfile" <<'EOF'
FROM scratch
COPY rootfs/ /
COPY warl /warl
WORKDIR /
ENV RUST_LOG=info,zenoh=warn,zenoh_transport=warn
EXPOSE 7447/tcp
ENTRYPOINT ["/warl"]
CMD ["--help"]
EOF

echo "build-scratch-image: packing $WARL_BIN with ${#libs[@]} libraries: ${libs[*]}"
docker build -q -t "$IMAGE" "$ctx"
docker run --rm "$IMAGE" --version
echo "build-scratch-image: $IMAGE ready ($(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.1f MB", $1/1e6}'))"
