#!/usr/bin/env bash
# A loopback cluster of `isocast serve` nodes behind HAProxy (issue 17,
# docs/SCALING.md), for trying the balancer and for tests/cluster:
#   scripts/cluster.sh start --nodes N --port P [--data DIR] [--orthanc URL]
#                            [--balance roundrobin]
#       N nodes on 127.0.0.1:P+1 .. P+N (names node1 .. nodeN), HAProxy on
#       127.0.0.1:P with deploy/haproxy.cfg.in; returns once HAProxy sees
#       every node up. --balance roundrobin replaces the URI hash (only to
#       compare against it: bench/cluster_balance.py).
#   scripts/cluster.sh status [--port P]
#       {"balancer": P, "nodes": [{"name", "port", "pid", "state"}]} (pid
#       null when the node is not running; state as HAProxy sees it: UP,
#       DOWN, MAINT, "DOWN 1/2" while rising, ...)
#   scripts/cluster.sh restart NAME [--port P]
#       one node: set to maint in HAProxy, SIGTERM (drain), started again,
#       back in HAProxy once its health checks pass (a dead node: started)
#   scripts/cluster.sh rolling-restart [--port P]
#       restart of every node, one after the other
#   scripts/cluster.sh stop [--port P]
#       SIGTERM to the nodes (drain) and HAProxy, then the run folder goes
# P defaults to 8080. The binary is $ISOCAST or build/cli/isocast. State
# (configuration, pids, logs, the admin socket) lives in a private folder
# (mode 0700) under $XDG_RUNTIME_DIR or $TMPDIR, never in the data folder.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
ISOCAST="${ISOCAST:-$ROOT/build/cli/isocast}"
BACKEND=isocast_nodes
# Debian's python3 (standard library only): a python3 earlier on PATH may be a slow shim.
PY=/usr/bin/python3
[ -x "$PY" ] || PY=python3

die() { echo "cluster.sh: $*" >&2; exit 1; }
# CLUSTER_TRACE=1: each step of a restart on stderr, with the time.
trace() { [ -z "${CLUSTER_TRACE:-}" ] || echo "cluster.sh: $(date +%T.%N | cut -c1-12) $*" >&2; }

cmd="${1:-}"
[ -n "$cmd" ] || die "usage: cluster.sh start|status|restart NAME|rolling-restart|stop [options]"
shift
target=""
if [ "$cmd" = restart ]; then
  target="${1:-}"
  [ -n "$target" ] || die "restart: which node (node1 ..)?"
  shift
fi
nodes=0 port=8080 data="" orthanc="" balance=uri
while [ $# -gt 0 ]; do
  case "$1" in
    --nodes) nodes="${2:?--nodes N}"; shift 2 ;;
    --port) port="${2:?--port P}"; shift 2 ;;
    --data) data="${2:?--data DIR}"; shift 2 ;;
    --orthanc) orthanc="${2:?--orthanc URL}"; shift 2 ;;
    --balance) balance="${2:?--balance uri|roundrobin}"; shift 2 ;;
    *) die "unknown option $1" ;;
  esac
done
[[ "$port" =~ ^[0-9]+$ ]] && [ "$port" -ge 1 ] && [ "$port" -le 65000 ] || die "--port: a port in [1, 65000]"
RUN="${XDG_RUNTIME_DIR:-${TMPDIR:-/tmp}}/isocast-cluster-$(id -u)-$port"
SOCK="$RUN/haproxy.sock"

# A command on HAProxy's admin socket; its answer on stdout.
hactl() {
  "$PY" - "$SOCK" "$1" <<'PY'
import socket, sys
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.settimeout(5)
s.connect(sys.argv[1])
s.sendall(sys.argv[2].encode() + b"\n")
out = b""
while True:
    b = s.recv(65536)
    if not b:
        break
    out += b
sys.stdout.write(out.decode())
PY
}

# HAProxy's status of a node (UP, DOWN, MAINT, "DOWN 1/2", ...).
node_state() {
  hactl "show stat" | awk -F, -v b="$BACKEND" -v s="$1" '$1 == b && $2 == s { print $18 }'
}

# Polls until `$@` succeeds, at most $1 seconds.
wait_for() {
  local limit="$1"; shift
  local end=$((SECONDS + limit))
  until "$@"; do
    [ "$SECONDS" -lt "$end" ] || return 1
    sleep 0.1
  done
}

alive() { [ -n "$1" ] && kill -0 "$1" 2>/dev/null; }
healthy() { curl -sf -o /dev/null --max-time 1 "http://127.0.0.1:$1/v1/health"; }
is_up() { [ "$(node_state "$1")" = UP ]; }
gone() { ! alive "$1"; }

# Starts node NAME on PORT (records its pid in $RUN/NAME.pid), then waits
# for its health check.
start_node() {
  launch_node "$1" "$2"
  wait_healthy "$1" "$2"
}

launch_node() {
  local name="$1" p="$2" args=()
  # Behind the balancer every connection comes from its address: the
  # per-client cap is the balancer's (maxconn), not the node's.
  printf '{"port": %d, "node_name": "%s", "drain_timeout_s": 5, "max_connections_per_client": 128}\n' \
    "$p" "$name" > "$RUN/$name.json"
  [ -f "$RUN/data" ] && args+=(--data "$(cat "$RUN/data")")
  [ -f "$RUN/orthanc" ] && args+=(--orthanc "$(cat "$RUN/orthanc")")
  setsid "$ISOCAST" serve --config "$RUN/$name.json" "${args[@]}" >> "$RUN/$name.log" 2>&1 < /dev/null &
  echo $! > "$RUN/$name.pid"
}

wait_healthy() {
  local name="$1" p="$2" pid end=$((SECONDS + 30))
  pid=$(node_pid "$name")
  until healthy "$p"; do
    alive "$pid" || die "$name exited: $(tail -n 3 "$RUN/$name.log")"
    [ "$SECONDS" -lt "$end" ] || die "$name did not answer /v1/health on port $p (see $RUN/$name.log)"
    sleep 0.1
  done
}

node_pid() { cat "$RUN/$1.pid" 2>/dev/null || true; }

# Drains and restarts one node, HAProxy told first.
restart_node() {
  local name="$1" p pid
  p=$(awk -v n="$name" '$1 == n { print $2 }' "$RUN/nodes")
  [ -n "$p" ] || die "no node $name"
  pid=$(node_pid "$name")
  hactl "set server $BACKEND/$name state maint" > /dev/null
  trace "$name: maint"
  if alive "$pid"; then
    kill -TERM "$pid"
    wait_for 20 gone "$pid" || { kill -KILL "$pid" 2>/dev/null || true; }
  fi
  trace "$name: stopped"
  start_node "$name" "$p"
  trace "$name: started"
  hactl "set server $BACKEND/$name state ready" > /dev/null
  wait_for 20 is_up "$name" || die "HAProxy does not see $name up again"
  trace "$name: up"
}

case "$cmd" in
  start)
    [[ "$nodes" =~ ^[0-9]+$ ]] && [ "$nodes" -ge 1 ] && [ "$nodes" -le 64 ] || die "--nodes: 1 to 64"
    case "$balance" in uri | roundrobin) ;; *) die "--balance: uri or roundrobin" ;; esac
    command -v haproxy > /dev/null || die "haproxy not found (scripts/setup.sh installs it)"
    [ -x "$ISOCAST" ] || die "no isocast binary at $ISOCAST (build it, or set ISOCAST)"
    [ ! -e "$RUN" ] || die "a cluster on port $port seems to run already ($RUN): stop it first"
    [ -z "$data" ] || [ -d "$data" ] || die "--data: $data is not a folder"
    [ $((port + nodes)) -le 65535 ] || die "--port: the nodes' ports P+1 .. P+N pass 65535"
    mkdir -m 700 -p "$RUN"
    # A start that fails half-way ends what it started.
    started=0
    trap '[ "$started" = 1 ] || "$0" stop --port "$port" > /dev/null 2>&1 || true' EXIT
    [ -n "$data" ] && (cd "$data" && pwd) > "$RUN/data"
    [ -n "$orthanc" ] && echo "$orthanc" > "$RUN/orthanc"
    servers=""
    : > "$RUN/nodes"
    for i in $(seq 1 "$nodes"); do
      name="node$i" p=$((port + i))
      echo "$name $p" >> "$RUN/nodes"
      servers+="    server $name 127.0.0.1:$p"$'\n'
      launch_node "$name" "$p"
    done
    while read -r name p; do wait_healthy "$name" "$p"; done < "$RUN/nodes"
    "$PY" - "$ROOT/deploy/haproxy.cfg.in" "$RUN/haproxy.cfg" "127.0.0.1:$port" "$SOCK" "$servers" "$balance" <<'PY'
import sys
src, dst, bind, sock, servers, balance = sys.argv[1:]
text = open(src).read().replace("@BIND@", bind).replace("@STATS_SOCKET@", sock)
if balance == "roundrobin":
    text = text.replace("    balance uri depth 3\n", "    balance roundrobin\n")
open(dst, "w").write(text.replace("@SERVERS@\n", servers))
PY
    haproxy -q -c -f "$RUN/haproxy.cfg" > "$RUN/haproxy.log" 2>&1 || die "haproxy refused its configuration: $(cat "$RUN/haproxy.log")"
    haproxy -D -p "$RUN/haproxy.pid" -f "$RUN/haproxy.cfg" >> "$RUN/haproxy.log" 2>&1 || die "haproxy did not start: $(cat "$RUN/haproxy.log")"
    for i in $(seq 1 "$nodes"); do
      wait_for 20 is_up "node$i" || die "HAProxy does not see node$i up"
    done
    started=1
    "$0" status --port "$port"
    ;;
  status)
    [ -f "$RUN/nodes" ] || die "no cluster on port $port"
    out="{\"balancer\": $port, \"nodes\": ["
    sep=""
    stats=$(hactl "show stat" 2> /dev/null || true)
    while read -r name p; do
      pid=$(node_pid "$name")
      alive "$pid" || pid=null
      state=$(awk -F, -v b="$BACKEND" -v s="$name" '$1 == b && $2 == s { print $18 }' <<< "$stats")
      out+="$sep{\"name\": \"$name\", \"port\": $p, \"pid\": $pid, \"state\": \"${state:-unknown}\"}"
      sep=", "
    done < "$RUN/nodes"
    echo "$out]}"
    ;;
  restart)
    [ -f "$RUN/nodes" ] || die "no cluster on port $port"
    restart_node "$target"
    ;;
  rolling-restart)
    [ -f "$RUN/nodes" ] || die "no cluster on port $port"
    mapfile -t names < <(awk '{ print $1 }' "$RUN/nodes")
    for name in "${names[@]}"; do restart_node "$name"; done
    ;;
  stop)
    [ -d "$RUN" ] || die "no cluster on port $port"
    pids=()
    for f in "$RUN"/*.pid; do
      [ -f "$f" ] || continue
      pid=$(cat "$f")
      if alive "$pid"; then kill -TERM "$pid"; pids+=("$pid"); fi
    done
    for pid in "${pids[@]}"; do
      wait_for 15 gone "$pid" || kill -KILL "$pid" 2>/dev/null || true
    done
    rm -rf "$RUN"
    ;;
  *) die "unknown command $cmd (start, status, restart, rolling-restart, stop)" ;;
esac
