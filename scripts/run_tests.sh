#!/usr/bin/env bash
# Run the test suite inside the overlay environment. Extra arguments go to pytest.
#
#   bash scripts/run_tests.sh --default-set [ARGS]   the default set (`make test`): -m "not slow"
#                                                    on TEST_WORKERS (default 2) xdist workers,
#                                                    printing the 15 slowest tests
#   bash scripts/run_tests.sh [ARGS]                 plain pytest ARGS in one process
#
# Exit code 5 (pytest collected no test) is a failure here: a green run must have run tests.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
# shellcheck disable=SC1091
source install/setup.bash
if [ "${1:-}" = "--default-set" ]; then
    shift
    set -- -m "not slow" -n "${TEST_WORKERS:-2}" --dist worksteal --durations=15 "$@"
fi
pytest "$@"
rc=$?
if [ "$rc" -eq 5 ]; then
    echo "run_tests: pytest collected no tests; treating that as a failure" >&2
    exit 1
fi
exit "$rc"
