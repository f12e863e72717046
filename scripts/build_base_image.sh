#!/usr/bin/env bash
# A local stand-in for python:3.11-slim, for hosts that reach Debian's mirrors but no
# container registry: Debian bookworm (minbase) with its Python 3.11, pip and venv,
# made by debootstrap and imported into podman as one layer. Like the official image,
# `python` and `pip` are on the PATH and pip may install into the system Python
# (Debian's EXTERNALLY-MANAGED marker is removed: the image is one application's).
# It trusts the certificate authorities this host added to its own (the *.crt files in
# /usr/local/share/ca-certificates: a TLS-inspecting proxy's, say), so that pip in a
# build reaches PyPI wherever this host does.
#
#   sudo scripts/build_base_image.sh [TAG]        # default localhost/railcosim-base:bookworm
#   podman build --build-arg BASE=localhost/railcosim-base:bookworm -t railcosim:latest .
#
# Settings (environment): SUITE (bookworm), MIRROR (http://deb.debian.org/debian),
# EXTRA_CA_DIR (/usr/local/share/ca-certificates; empty: trust Debian's set only),
# FORCE=1 to rebuild a TAG that exists already (it is kept otherwise).
# Needs root, debootstrap and podman (Debian: apt-get install debootstrap podman).
set -euo pipefail

TAG="${1:-localhost/railcosim-base:bookworm}"
SUITE="${SUITE:-bookworm}"
MIRROR="${MIRROR:-http://deb.debian.org/debian}"
EXTRA_CA_DIR="${EXTRA_CA_DIR-/usr/local/share/ca-certificates}"

die() { echo "build_base_image: $*" >&2; exit 1; }

[ "$(id -u)" = 0 ] || die "debootstrap needs root (run it with sudo)"
for tool in debootstrap podman tar; do
  command -v "$tool" >/dev/null 2>&1 || die "$tool not found (Debian: apt-get install $tool)"
done
if podman image exists "$TAG" && [ "${FORCE:-0}" != 1 ]; then
  echo "build_base_image: $TAG exists already (FORCE=1 rebuilds it)"
  exit 0
fi

OLD_ID="$(podman image inspect --format '{{.Id}}' "$TAG" 2>/dev/null || true)"
ROOTFS="$(mktemp -d "${TMPDIR:-/tmp}/railcosim-base.XXXXXX")"
trap 'rm -rf "$ROOTFS" "$ROOTFS.log"' EXIT
trap 'exit 143' TERM INT

echo "build_base_image: debootstrap $SUITE from $MIRROR into $ROOTFS"
debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
  "$SUITE" "$ROOTFS" "$MIRROR" >"$ROOTFS.log" 2>&1 \
  || { tail -n 20 "$ROOTFS.log" >&2; die "debootstrap failed"; }

# What python:3.11-slim offers that Debian's python3 does not by default.
rm -f "$ROOTFS"/usr/lib/python3*/EXTERNALLY-MANAGED
ln -sf /usr/bin/python3 "$ROOTFS/usr/local/bin/python"
ln -sf /usr/bin/pip3 "$ROOTFS/usr/local/bin/pip"
if [ -n "$EXTRA_CA_DIR" ] && ls "$EXTRA_CA_DIR"/*.crt >/dev/null 2>&1; then
  cp "$EXTRA_CA_DIR"/*.crt "$ROOTFS/usr/local/share/ca-certificates/"
  chroot "$ROOTFS" update-ca-certificates >/dev/null 2>&1
  echo "build_base_image: trusts $(ls "$EXTRA_CA_DIR"/*.crt | wc -l) extra CA(s) from $EXTRA_CA_DIR"
fi
chroot "$ROOTFS" python --version >/dev/null || die "python does not run in the new root"
# A container image needs no package lists, caches or documentation.
rm -rf "$ROOTFS"/var/lib/apt/lists/* "$ROOTFS"/var/cache/apt/*.bin \
  "$ROOTFS"/var/cache/apt/archives/*.deb "$ROOTFS"/usr/share/doc/* "$ROOTFS"/usr/share/man/*

echo "build_base_image: importing as $TAG"
tar --numeric-owner -C "$ROOTFS" -c . \
  | podman import --quiet \
      --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
      --change 'ENV LANG=C.UTF-8' \
      --change 'CMD ["python3"]' \
      - "$TAG" >/dev/null
if [ -n "$OLD_ID" ]; then  # the image FORCE replaced, unless something still uses it
  podman rmi "$OLD_ID" >/dev/null 2>&1 || true
fi
podman run --rm "$TAG" python -c "import sys, venv, pip; print('build_base_image: ' + sys.version.split()[0])"
echo "build_base_image: $TAG ready"
