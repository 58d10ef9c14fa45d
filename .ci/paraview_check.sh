#!/usr/bin/env bash
# ParaView check: the outputs of `dsph-post run sample_data/...` opened in the real ParaView.
#
#   bash .ci/paraview_check.sh                 install ParaView if needed, run, check
#   bash .ci/paraview_check.sh --install-only  only install (call before the test suite, so
#                                              tests/test_paraview.py finds pvbatch in CI)
#
# Environment: DSPH_POST (the dsph-post to run, default .venv/bin/dsph-post), SAMPLE (the case
# output directory to process, default sample_data/CaseSloshing_out), PVCHECK_OUT (where to
# write the run's outputs, default a temp dir removed at exit), PVCHECK_PNG (where to keep the
# check render, default inside that dir).
set -euo pipefail
cd "$(dirname "$0")/.."

install_paraview() {
  # Debian's pvbatch is in `paraview`; paraview.simple is in `python3-paraview` (only a
  # Recommends of paraview, so name it); xvfb gives the display pvbatch renders into.
  local need=()
  command -v pvbatch >/dev/null 2>&1 || need+=(paraview)
  [ -d /usr/lib/python3/dist-packages/paraview ] || need+=(python3-paraview)
  command -v xvfb-run >/dev/null 2>&1 || need+=(xvfb)
  if [ "${#need[@]}" -eq 0 ]; then
    echo "ParaView already installed: $(pvbatch --version 2>/dev/null | tail -n 1)"
    return
  fi
  local sudo=()
  [ "$(id -u)" -eq 0 ] || sudo=(sudo)
  local start=$SECONDS
  echo "installing ${need[*]} (apt, no recommends)..."
  "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get update -qq
  "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
    --no-install-recommends paraview python3-paraview xvfb >/dev/null
  echo "installed in $((SECONDS - start)) s: $(pvbatch --version 2>/dev/null | tail -n 1)"
}

install_paraview
if [ "${1:-}" = "--install-only" ]; then
  exit 0
fi

DSPH_POST="${DSPH_POST:-.venv/bin/dsph-post}"
SAMPLE="${SAMPLE:-sample_data/CaseSloshing_out}"
if [ ! -x "$DSPH_POST" ] && ! command -v "$DSPH_POST" >/dev/null 2>&1; then
  echo "paraview_check: FAIL: $DSPH_POST not found (make venv, or set DSPH_POST)" >&2
  exit 1
fi
if [ ! -e "$SAMPLE" ]; then
  echo "paraview_check: FAIL: sample data $SAMPLE missing (make sample-data, or set SAMPLE)" >&2
  exit 1
fi
if [ -n "${PVCHECK_OUT:-}" ]; then
  OUT="$PVCHECK_OUT"
  mkdir -p "$OUT"
else
  OUT="$(mktemp -d -t dsph_pvcheck.XXXXXX)"
  trap 'rm -rf "$OUT"' EXIT
fi
PNG="${PVCHECK_PNG:-$OUT/pvcheck_disc_count.png}"

echo "dsph-post run $SAMPLE -o $OUT"
"$DSPH_POST" run "$SAMPLE" -o "$OUT"

start=$SECONDS
run_pvbatch=(pvbatch)
[ -n "${DISPLAY:-}" ] || run_pvbatch=(xvfb-run -a pvbatch)
"${run_pvbatch[@]}" .ci/pvcheck.py "$OUT" --png "$PNG"
echo "pvbatch check took $((SECONDS - start)) s"
