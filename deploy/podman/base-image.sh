#!/usr/bin/env bash
# A base image for the compose file made offline from Debian's packages, for machines that reach no image
# registry (the official Python image cannot be pulled there). Does nothing if the image exists.
#   deploy/podman/base-image.sh [NAME]      default NAME: localhost/fleet-base:bookworm
# Needs root, podman and debootstrap (Debian packages); takes about a minute the first time.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
name=${1:-localhost/fleet-base:bookworm}
export CONTAINERS_CONF=${CONTAINERS_CONF:-$here/containers.conf}
if podman image exists "$name"; then
    echo "$name: present"
    exit 0
fi
# the Debian mirror apt already uses (no other host is contacted)
# (uncommented lines only; either file may be missing, which must not end the script under pipefail)
mirror=$({ cat /etc/apt/sources.list /etc/apt/sources.list.d/*.list /etc/apt/sources.list.d/*.sources 2>/dev/null || true; } \
    | grep -vE '^[[:space:]]*#' | grep -oE 'https?://[^ ]+/debian/?' | grep -v security | head -n 1 || true)
mirror=${mirror:-http://deb.debian.org/debian}
root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
debootstrap --variant=minbase --include=python3,python3-venv,python3-pip bookworm "$root" "$mirror" > "$root.log" 2>&1 \
    || { tail -n 20 "$root.log" >&2; exit 1; }
tar -C "$root" -c . | podman import - "$name" > /dev/null
rm -f "$root.log"
echo "$name: made from $mirror"
