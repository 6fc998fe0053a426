#!/usr/bin/env bash
# A throwaway PostgreSQL cluster for the tests (Debian's PostgreSQL 15).
#   eval "$(bash .ci/pg-cluster.sh start)"   initdb into a temporary directory as the unprivileged
#                                           `postgres` user (initdb refuses root), start it on a
#                                           free loopback port with its socket in that directory,
#                                           print the exports: AFDI_TEST_PG (the URL the tests
#                                           read) and AFDI_PG_CLUSTER (the directory)
#   bash .ci/pg-cluster.sh start PID         the same, and stop it once process PID has ended
#   bash .ci/pg-cluster.sh stop              stop it (immediately) and remove the directory
#   bash .ci/pg-cluster.sh restart           stop and start it again on the same port
# Trust authentication, on 127.0.0.1 only; fsync off: nothing in it outlives the run.
set -euo pipefail
BIN=${AFDI_PG_BIN:-/usr/lib/postgresql/15/bin}

as_owner() {
  if [ "$(id -u)" = 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi
}

pg_start() {
  local dir=$1 port=$2
  as_owner "$BIN/pg_ctl" -D "$dir/data" -l "$dir/log" -w -t 30 \
    -o "-p $port -k $dir -c listen_addresses=127.0.0.1 -c fsync=off -c synchronous_commit=off -c max_connections=400" \
    start >/dev/null
}

case "${1:-}" in
  start)
    if [ ! -x "$BIN/initdb" ]; then
      echo "pg-cluster: $BIN/initdb not found (apt-get install postgresql-15)" >&2
      exit 1
    fi
    dir=$(mktemp -d /tmp/afdi-pg.XXXXXX)
    chmod 755 "$dir"
    if [ "$(id -u)" = 0 ]; then chown postgres: "$dir"; fi
    as_owner "$BIN/initdb" -D "$dir/data" -U postgres --auth=trust -E UTF8 --no-sync >"$dir/initdb.log" 2>&1 \
      || { cat "$dir/initdb.log" >&2; exit 1; }
    port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    echo "$port" >"$dir/port"
    pg_start "$dir" "$port" || { cat "$dir/log" >&2; exit 1; }
    # with a process id: stop the cluster when that process ends (the tests start their own
    # cluster this way when AFDI_TEST_PG is unset)
    if [ -n "${2:-}" ]; then
      AFDI_PG_CLUSTER=$dir nohup bash -c 'while kill -0 "$1" 2>/dev/null; do sleep 1; done; bash "$2" stop' \
        watchdog "$2" "$0" </dev/null >/dev/null 2>&1 &
    fi
    echo "export AFDI_PG_CLUSTER=$dir"
    echo "export AFDI_TEST_PG=postgresql://postgres@127.0.0.1:$port/postgres"
    ;;
  stop)
    dir=${AFDI_PG_CLUSTER:?AFDI_PG_CLUSTER is not set}
    as_owner "$BIN/pg_ctl" -D "$dir/data" -m immediate -w stop >/dev/null 2>&1 || true
    rm -rf "$dir"
    ;;
  restart)
    dir=${AFDI_PG_CLUSTER:?AFDI_PG_CLUSTER is not set}
    as_owner "$BIN/pg_ctl" -D "$dir/data" -m fast -w stop >/dev/null
    pg_start "$dir" "$(cat "$dir/port")"
    ;;
  *)
    echo "usage: $0 start|stop|restart" >&2
    exit 2
    ;;
esac
