#!/usr/bin/env bash
# Two test hosts on this machine: network namespaces NAMEa and NAMEb joined
# by a veth pair (10.201.0.1 and 10.201.0.2), for runs that span hosts.
# Needs root (CI has it).
#   deploy/netns.sh up NAME          # create both, link up
#   deploy/netns.sh cut NAME         # the link goes down (the cable pulled)
#   deploy/netns.sh restore NAME     # and up again
#   deploy/netns.sh head NAME CMD…   # CMD in NAMEa
#   deploy/netns.sh host NAME CMD…   # CMD in NAMEb, with a /dev/shm and an
#                                    # iceoryx2 folder (/tmp/hindsight-UID)
#                                    # of its own, so that the
#                                    # two hosts share nothing but the link;
#                                    # with HS_SHM_REPORT=FILE it writes there
#                                    # what CMD left in them
#   deploy/netns.sh beside NAME CMD… # CMD on the host NAMEb, in the mount
#                                    # namespace of what runs there already
#   deploy/netns.sh down NAME        # remove both (and what runs in them)
set -euo pipefail
cmd=${1:?usage: netns.sh up|cut|restore|head|host|beside|down NAME [CMD…]}
name=${2:?a name}
shift 2
a=${name}a
b=${name}b
case "$cmd" in
up)
    ip netns add "$a"
    ip netns add "$b"
    ip link add "${name}va" type veth peer name "${name}vb"
    ip link set "${name}va" netns "$a"
    ip link set "${name}vb" netns "$b"
    ip -n "$a" addr add 10.201.0.1/24 dev "${name}va"
    ip -n "$b" addr add 10.201.0.2/24 dev "${name}vb"
    for n in "$a" "$b"; do ip -n "$n" link set lo up; done
    ip -n "$a" link set "${name}va" up
    ip -n "$b" link set "${name}vb" up
    ;;
cut) ip -n "$a" link set "${name}va" down ;;
restore) ip -n "$a" link set "${name}va" up ;;
head) exec ip netns exec "$a" "$@" ;;
host)
    # A mount namespace of its own: a private /dev/shm and iceoryx2 folder.
    exec ip netns exec "$b" unshare --mount --propagation private bash -c '
        mount -t tmpfs -o mode=1777 hs-host-shm /dev/shm
        iox=/tmp/hindsight-$(id -u)
        mkdir -p -m 0700 "$iox"
        mount -t tmpfs -o mode=0700 hs-host-iox2 "$iox"
        set +e
        "$@"
        rc=$?
        if [ -n "${HS_SHM_REPORT:-}" ]; then
            (ls -A /dev/shm; find "$iox" -type f) > "$HS_SHM_REPORT" 2>&1
        fi
        exit $rc' host "$@"
    ;;
beside)
    # A hindsight launcher (`join`) in NAMEb runs in the host's mount namespace.
    pid=
    for p in $(ip netns pids "$b"); do
        if tr '\0' ' ' < "/proc/$p/cmdline" 2>/dev/null | grep -q 'hindsight join'; then pid=$p; break; fi
    done
    [ -n "$pid" ] || { echo "nothing runs on $b" >&2; exit 1; }
    exec nsenter -t "$pid" -m -n "$@"
    ;;
down)
    # What still runs in a namespace goes with it: SIGTERM (a launcher
    # then stops its run and cleans up), SIGKILL after 10 s.
    for n in "$a" "$b"; do
        for p in $(ip netns pids "$n" 2>/dev/null); do kill "$p" 2>/dev/null || true; done
    done
    for _ in $(seq 100); do
        [ -z "$(ip netns pids "$a" 2>/dev/null)$(ip netns pids "$b" 2>/dev/null)" ] && break
        sleep 0.1
    done
    for n in "$a" "$b"; do
        for p in $(ip netns pids "$n" 2>/dev/null); do kill -9 "$p" 2>/dev/null || true; done
        ip netns del "$n" 2>/dev/null || true
    done
    ;;
*) echo "unknown command $cmd" >&2; exit 2 ;;
esac
