#!/usr/bin/env bash
# Run the whole suite on SQLite and PostgreSQL. PostgreSQL is started if it is down (on this
# machine's cluster); under CI the PostgreSQL tests fail, rather than skip, when it is
# unreachable. The test files are shared out over DRIFT_TEST_WORKERS pytest-xdist workers
# (default: one per core, at most 4; 0 runs them in this process); each worker has its own
# throwaway PostgreSQL database and free ports. Extra arguments go to pytest.
set -u
cd "$(dirname "$0")/.."
PG_URL=${DRIFT_TEST_POSTGRES_URL:-postgresql+psycopg://postgres@127.0.0.1:5432/test}
export DRIFT_TEST_POSTGRES_URL=$PG_URL

pg_up() { .venv/bin/python - "$PG_URL" <<'PY'
import sys
import psycopg
url = sys.argv[1].replace("postgresql+psycopg://", "postgresql://")
try:
    psycopg.connect(url, connect_timeout=3).close()
except Exception:
    sys.exit(1)
PY
}

if ! pg_up; then
  if command -v pg_ctlcluster >/dev/null 2>&1 && [ -d /etc/postgresql ]; then
    echo "PostgreSQL is down: starting the local cluster"
    pg_ctlcluster --skip-systemctl-redirect "$(ls /etc/postgresql | head -n 1)" main start || true
    for _ in $(seq 1 20); do pg_up && break; sleep 0.5; done
  fi
  pg_up || echo "PostgreSQL is unreachable at $PG_URL: its tests will $( [ -n "${CI:-}" ] && echo fail || echo skip )"
fi

cores=$(nproc 2>/dev/null || echo 1)
WORKERS=${DRIFT_TEST_WORKERS:-$(( cores < 4 ? cores : 4 ))}
# a file per worker, dealt out in collection order (tests/conftest.py puts the long ones
# first), not by its number of tests
exec .venv/bin/pytest -n "$WORKERS" --dist loadfile --no-loadscope-reorder "$@"
