#!/bin/sh
# Builds a local Debian base image for the Dockerfile, for machines that cannot pull
# python:3.11-slim from Docker Hub but can reach a Debian mirror:
#
#   docker/base-from-debian.sh [IMAGE]          # default IMAGE: pumpsched-base:bookworm
#   docker build --build-arg BASE=pumpsched-base:bookworm -t pumpsched .
#
# A minbase bookworm root file system (debootstrap; installed if missing) with Debian's
# python3 (3.11), python3-venv, ca-certificates, and what the python:3.11-slim image also
# has for run time (libgomp1 for torch / scikit-learn, tzdata, netbase), imported with
# `docker import`. Needs root and a running Docker daemon. Environment: SUITE (bookworm),
# MIRROR (http://deb.debian.org/debian), TMPDIR (where the root file system is built).
set -eu
IMAGE=${1:-pumpsched-base:bookworm}
SUITE=${SUITE:-bookworm}
MIRROR=${MIRROR:-http://deb.debian.org/debian}
PACKAGES=python3,python3-venv,ca-certificates,libgomp1,tzdata,netbase

command -v debootstrap >/dev/null || { apt-get update && apt-get install -y debootstrap; }

ROOTFS=$(mktemp -d "${TMPDIR:-/tmp}/pumpsched-rootfs.XXXXXX")
cleanup() {
    for m in dev/pts dev proc sys; do   # left mounted only if debootstrap failed midway
        mountpoint -q "$ROOTFS/$m" 2>/dev/null && umount -l "$ROOTFS/$m"
    done
    rm -rf --one-file-system "$ROOTFS"
}
trap cleanup EXIT

debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$ROOTFS" "$MIRROR"
# Smaller: no package caches or lists, documentation or manual pages.
chroot "$ROOTFS" apt-get clean
rm -rf "$ROOTFS"/var/lib/apt/lists/* "$ROOTFS"/usr/share/doc/* "$ROOTFS"/usr/share/man/* \
    "$ROOTFS"/usr/share/info/* "$ROOTFS"/var/cache/debconf/*-old "$ROOTFS"/var/log/*.log

tar --numeric-owner -C "$ROOTFS" -c . | docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["/bin/bash"]' \
    --message "debootstrap --variant=minbase $SUITE + $PACKAGES" - "$IMAGE"
docker image ls "$IMAGE"
