#!/bin/sh
# Run COMMAND as UID with /results writable: the master's entrypoint in docker-compose.yml.
#
#   as_results_owner.sh UID COMMAND [ARG...]
#
# (AS_RESULTS_OWNER_DIR=DIR: DIR instead of /results.)
# A bind mount whose host directory does not exist yet (./results on a fresh clone) is
# created by the container engine, owned by root: started as root, this gives such a
# directory (root's and empty) to UID:UID, then runs COMMAND as UID:UID with no other
# groups (setpriv). A /results that UID cannot write and that is not such a directory is
# refused, naming the directory and the uid, before COMMAND starts. Started as any other
# user, it runs COMMAND as that user, after the same check.
set -eu
dir="${AS_RESULTS_OWNER_DIR:-/results}"

die() { echo "as_results_owner: $*" >&2; exit 2; }

[ "$#" -ge 2 ] || die "usage: as_results_owner.sh UID COMMAND [ARG...]"
uid="$1"
shift
case "$uid" in
  '' | *[!0-9]*) die "UID must be a number, got '$uid' (RAILCOSIM_UID)" ;;
esac
[ -d "$dir" ] || die "$dir is not a directory (the ./results volume is missing)"

if [ "$(id -u)" = 0 ] && [ "$uid" != 0 ]; then
  if [ "$(stat -c %u "$dir")" = 0 ] && [ -z "$(ls -A "$dir")" ]; then
    chown "$uid:$uid" "$dir"
  fi
  setpriv --reuid="$uid" --regid="$uid" --clear-groups test -w "$dir" \
    || die "$dir (./results on the host) is not writable by uid $uid (RAILCOSIM_UID):" \
           "give it to that uid (chown $uid ./results) or set RAILCOSIM_UID to its owner"
  exec setpriv --reuid="$uid" --regid="$uid" --clear-groups -- "$@"
fi
[ "$(id -u)" = "$uid" ] || die "started as uid $(id -u), not as root nor as uid $uid"
[ -w "$dir" ] || die "$dir (./results on the host) is not writable by uid $uid"
exec "$@"
