# Sourced by .ci/run: a throwaway PostgreSQL server on loopback for the Optuna multi-worker test.
# start_postgres exports SB3_DIFFSUBGOAL_POSTGRES_URL; stop_postgres stops the server and deletes its data.

_as_postgres() {
  # from / : the postgres user may not enter the (mktemp, 0700) clone that CI runs in
  if [ "$(id -u)" = 0 ]; then (cd / && su postgres -s /bin/bash -c "$1"); else bash -c "$1"; fi
}

start_postgres() {
  if ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1; then
    local sudo=""
    [ "$(id -u)" = 0 ] || sudo="sudo"
    $sudo apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -q postgresql >/dev/null
  fi
  PG_BIN=$(dirname "$(ls -d /usr/lib/postgresql/*/bin/initdb | sort -V | tail -1)")
  PG_DATA=$(mktemp -d /tmp/sb3-diffsubgoal-pg.XXXXXX)
  [ "$(id -u)" = 0 ] && chown postgres "$PG_DATA"
  local port
  port=$(python3 -c "import socket; s = socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])")
  _as_postgres "'$PG_BIN/initdb' -D '$PG_DATA' -A trust -U optuna >/dev/null"
  _as_postgres "'$PG_BIN/pg_ctl' -D '$PG_DATA' -l '$PG_DATA/server.log' -w \
    -o \"-c listen_addresses=127.0.0.1 -p $port -k '$PG_DATA'\" start >/dev/null"
  _as_postgres "'$PG_BIN/createdb' -h 127.0.0.1 -p $port -U optuna optuna"
  export SB3_DIFFSUBGOAL_POSTGRES_URL="postgresql://optuna@127.0.0.1:$port/optuna"
  echo "PostgreSQL test server: $SB3_DIFFSUBGOAL_POSTGRES_URL"
}

stop_postgres() {
  if [ -n "${PG_DATA:-}" ] && [ -d "$PG_DATA" ]; then
    _as_postgres "'$PG_BIN/pg_ctl' -D '$PG_DATA' -m fast -w stop >/dev/null" || true
    rm -rf "$PG_DATA"
  fi
}
