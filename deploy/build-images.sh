#!/usr/bin/env bash
# Build the images etmapg-learner:local and etmapg-actor:local from nothing (FROM scratch): no
# registry can be reached, so each image holds only its binary (debug info stripped), the shared
# libraries ldd lists for it, the dynamic loader, a passwd entry for the unprivileged user 10001
# and a /tmp.
#
# Usage: deploy/build-images.sh [BIN_DIR]   (default target/debug, relative to the repository root;
#        build the binaries first with `cargo build --bins --locked`)
# Environment: LEARNER_IMAGE, ACTOR_IMAGE override the image names.
set -euo pipefail

deploy_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo_root=$(dirname "$deploy_dir")
cd "$repo_root"

bin_dir=${1:-target/debug}
learner_image=${LEARNER_IMAGE:-etmapg-learner:local}
actor_image=${ACTOR_IMAGE:-etmapg-actor:local}

# The numeric user the images run as; the k8s manifests use the same number.
app_uid=10001

for tool in docker ldd strip; do
  command -v "$tool" >/dev/null || { echo "build-images: $tool is not installed" >&2; exit 1; }
done
for binary in learner actor; do
  [[ -x "$bin_dir/$binary" ]] || {
    echo "build-images: $bin_dir/$binary not found; build it first (cargo build --bins --locked)" >&2
    exit 1
  }
done

context_root=$(mktemp -d "${TMPDIR:-/tmp}/etmapg-images.XXXXXX")
trap 'rm -rf "$context_root"' EXIT

# The absolute paths of the shared objects a binary loads, the loader among them, as ldd reports
# them ("libc.so.6 => /lib/x86_64-linux-gnu/libc.so.6 (0x...)", "/lib64/ld-linux-x86-64.so.2
# (0x...)"). linux-vdso has no file; a statically linked binary has none at all.
shared_objects() {
  local binary=$1 listing
  if ! listing=$(ldd "$binary" 2>&1); then
    if grep -q 'not a dynamic executable' <<<"$listing"; then
      return 0
    fi
    echo "build-images: ldd $binary failed: $listing" >&2
    return 1
  fi
  if grep -q 'not found' <<<"$listing"; then
    echo "build-images: $binary links a library that is not installed:" >&2
    grep 'not found' <<<"$listing" >&2
    return 1
  fi
  awk '$2 == "=>" && $3 ~ /^\// { print $3; next } $1 ~ /^\// { print $1 }' <<<"$listing"
}

# stage_rootfs BINARY CONTEXT: CONTEXT/rootfs becomes the image's root filesystem.
stage_rootfs() {
  local binary=$1 context=$2 rootfs=$2/rootfs name object
  name=$(basename "$binary")
  mkdir -p "$rootfs/etc" "$rootfs/tmp" "$context/data"
  chmod 1777 "$rootfs/tmp"

  cp "$binary" "$rootfs/$name"
  strip --strip-debug "$rootfs/$name"

  # Copied to the very path ldd printed, symlinks followed (on Debian /lib64/ld-linux-x86-64.so.2
  # is a link into /lib/x86_64-linux-gnu), because that is where the loader and the binary's
  # PT_INTERP look for them in an image without ld.so.cache.
  while IFS= read -r object; do
    mkdir -p "$rootfs$(dirname "$object")"
    cp -L "$object" "$rootfs$object"
  done < <(shared_objects "$binary")

  # A name for the user 10001, and the resolver order glibc uses for the learner's service name.
  printf 'root:x:0:0:root:/:/nonexistent\netmapg:x:%s:%s:etmapg:/data:/nonexistent\n' \
    "$app_uid" "$app_uid" >"$rootfs/etc/passwd"
  printf 'root:x:0:\netmapg:x:%s:\n' "$app_uid" >"$rootfs/etc/group"
  printf 'hosts: files dns\n' >"$rootfs/etc/nsswitch.conf"
}

build_image() {
  local name=$1 image=$2 context=$context_root/$1
  mkdir -p "$context"
  stage_rootfs "$bin_dir/$name" "$context"
  echo "build-images: $image from $bin_dir/$name ($(du -sh "$context/rootfs" | cut -f1) staged)"
  # The build's output (the legacy builder's deprecation notice among it) only when it fails.
  if ! docker build --quiet --tag "$image" --file "$deploy_dir/$name.Dockerfile" "$context" \
    >"$context/build.log" 2>&1; then
    cat "$context/build.log" >&2
    echo "build-images: docker build of $image failed" >&2
    return 1
  fi
}

build_image learner "$learner_image"
build_image actor "$actor_image"
docker image ls --format '{{.Repository}}:{{.Tag}}  {{.Size}}' | grep -E "^(${learner_image}|${actor_image}) "
