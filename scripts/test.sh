#!/usr/bin/env bash
# make test: colcon test of every package (gated on colcon test-result, since colcon test can
# exit 0 with failing tests), then pytest on tests/. Fails on any failure and on zero tests.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
set +u
# shellcheck disable=SC1091
. "$root/env.sh"
set -u
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# A distinct domain per test run so parallel runs on one machine do not cross (10..109).
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 100) + 10 ))}"
echo "test: ROS_DOMAIN_ID=$ROS_DOMAIN_ID, discovery $ROS_AUTOMATIC_DISCOVERY_RANGE"

cd ros2_ws
rm -rf build/*/pytest.xml build/*/test_results
colcon test --event-handlers console_direct+ --return-code-on-test-failure \
  --pytest-args -p no:cacheprovider || true
# The gate: non-zero on any failed or errored test.
colcon test-result --verbose
total=$(colcon test-result --all | sed -n 's/^Summary: \([0-9]*\) tests.*/\1/p')
if [ -z "$total" ] || [ "$total" -eq 0 ]; then
  echo "test: colcon ran no tests" >&2
  exit 1
fi
echo "test: colcon test passed ($total tests)"
cd "$root"

# Cross-package tests. pytest exits 5 when it collects nothing: that is a failure too.
set +e
python3 -m pytest tests -p no:cacheprovider "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "test: pytest collected no tests in tests/" >&2
  exit 1
fi
exit "$rc"
