#!/usr/bin/env bash
# Run the test suite inside the overlay environment. Extra arguments go to pytest.
# Exit code 5 (pytest collected no test) is a failure here: a green run must have run tests.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
# shellcheck disable=SC1091
source install/setup.bash
pytest "$@"
rc=$?
if [ "$rc" -eq 5 ]; then
    echo "run_tests: pytest collected no tests; treating that as a failure" >&2
    exit 1
fi
exit "$rc"
