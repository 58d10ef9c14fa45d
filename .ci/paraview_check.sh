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
# check render, default inside that dir), DSPH_DATA (the real DualSPHysics data, default
# ../shared/dualsphysics: parts 4-5 of its real 2D run are checked the same way, and
# `dsph-post paraview --array vorticity --threshold coherent --png` is run on them; missing
# data fails the check in CI, CI=true, and is skipped elsewhere).
set -euo pipefail
cd "$(dirname "$0")/.."

install_paraview() {
  # Debian's pvbatch is in `paraview`; paraview.simple is in `python3-paraview` (only a
  # Recommends of paraview, so name it); xvfb gives the display pvbatch renders into.
  local need=()
  command -v pvbatch >/dev/null 2>&1 || need+=(paraview)
  [ -d /usr/lib/python3/dist-packages/paraview ] || need+=(python3-paraview)
  command -v xvfb-run >/dev/null 2>&1 || need+=(xvfb)
  command -v xwd >/dev/null 2>&1 || need+=(x11-apps)  # the GUI screenshot (xwd)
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
    --no-install-recommends paraview python3-paraview xvfb x11-apps >/dev/null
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
# Xvfb -noreset: by default Xvfb resets when its last client leaves, and pvbatch leaves
# after probing OpenGL and connects again to render; a connection during the reset fails
# ("bad X server connection", SIGABRT, exit 134: the CI run of 2026-12-21 died so, twice in
# a row; here 4 of 10 starts without it, 0 of 12 with it): taken from pv.XVFB_ARGS.
# A DISPLAY with no X server behind it counts as none (dsph_post.paraview.display_usable).
PYTHON="$(dirname "$DSPH_POST")/python"
[ -x "$PYTHON" ] || PYTHON=python3
XVFB_ARGS="$("$PYTHON" -c 'from dsph_post.paraview import XVFB_ARGS; print(XVFB_ARGS)')"
run_pvbatch=(xvfb-run -a -s "$XVFB_ARGS" pvbatch)
if [ -n "${DISPLAY:-}" ]; then
  if "$PYTHON" -c 'import os, sys; from dsph_post.paraview import display_usable as d
sys.exit(0 if d(os.environ["DISPLAY"]) else 1)'; then
    run_pvbatch=(pvbatch)
  else
    echo "DISPLAY=$DISPLAY has no X server answering: pvbatch runs under xvfb-run"
  fi
fi
# pvbatch under a fresh Xvfb can abort while probing OpenGL on a loaded machine (SIGABRT,
# exit 134); start it once more then, as dsph_post.paraview.run_pvbatch does.
pvbatch_retry() {
  local rc=0
  "${run_pvbatch[@]}" "$@" || rc=$?
  if [ "$rc" -eq 134 ] || [ "$rc" -eq 139 ]; then
    echo "pvbatch crashed (exit $rc); starting it once more"
    sleep 1
    rc=0
    "${run_pvbatch[@]}" "$@" || rc=$?
  fi
  return "$rc"
}
pvbatch_retry .ci/pvcheck.py "$OUT" --png "$PNG"
echo "pvbatch check took $((SECONDS - start)) s"

# The real 2D run (DualSPHysics v5.0, bi4: walls, a piston and floating bodies among the
# particles): every stage, pvcheck, and the coherent-threshold view rendered by pvbatch.
DATA="${DSPH_DATA:-../shared/dualsphysics}"
REAL="$DATA/v5.0-CaseOpenFtMove_out"
if [ ! -d "$REAL" ]; then
  if [ "${CI:-}" = "true" ] || [ "${CI:-}" = "1" ]; then
    echo "paraview_check: FAIL: real data $REAL missing (set DSPH_DATA)" >&2
    exit 1
  fi
  echo "paraview_check: real data $REAL not found: real-run check skipped"
  exit 0
fi
REAL_OUT="$OUT/real"
start=$SECONDS
echo "dsph-post run $REAL -o $REAL_OUT --parts 4-5"
"$DSPH_POST" run "$REAL" -o "$REAL_OUT" --parts 4-5
pvbatch_retry .ci/pvcheck.py "$REAL_OUT" --png "$REAL_OUT/pvcheck_disc_count.png"
"$DSPH_POST" paraview "$REAL_OUT" --array vorticity --threshold coherent --png "$REAL_OUT/png"
echo "real-run check took $((SECONDS - start)) s"

# The reader plugin (dsph_post/paraview_plugin) on the v5.4 runs (bi4): the 2D sloshing tank
# through its case XML, the 3D dam break through a part, and an output folder through its
# manifest; then `dsph-post export` read back by ParaView's XDMF and PVD readers. The values
# are compared with dp.read (and the .vtp files) by the tests named at the end of this section.
start=$SECONDS
PLUGIN="$("$DSPH_POST" paraview --plugin-path)"
TANK="$DATA/v5.4-CaseSloshingMotion_dp0.004_out"
DAM="$DATA/v5.4-CaseDambreak3D_dp0.02_out"
pvbatch_retry .ci/pvplugin.py "$TANK/CaseSloshingMotion.xml" --plugin "$PLUGIN"
pvbatch_retry .ci/pvplugin.py "$DAM/data/Part_0010.bi4" --plugin "$PLUGIN"
pvbatch_retry .ci/pvplugin.py "$REAL_OUT/manifest.json" --plugin "$PLUGIN"
"$DSPH_POST" export "$REAL_OUT" --format xdmf
pvbatch_retry .ci/pvplugin.py "$REAL_OUT/export/CaseOpenFtMove.xdmf" --reader xdmf
"$DSPH_POST" export "$REAL_OUT" --format vtu
pvbatch_retry .ci/pvplugin.py "$REAL_OUT/export/CaseOpenFtMove.pvd" --reader pvd
# tests/test_paraview_plugin.py and tests/test_export.py compare these readers' values with
# dp.read and the .vtp files; they run in `make test` (CI runs it next), not twice here.
echo "plugin and export check took $((SECONDS - start)) s"

# The GUI with the plugin loaded, under Xvfb: the dam break's last part coloured by Press
# (.ci/pvgui.py), a screenshot of the screen (xwd), kept as PVCHECK_GUI_PNG.
GUI_PNG="${PVCHECK_GUI_PNG:-$OUT/paraview_plugin_gui.png}"
READY="$OUT/pvgui.ready"
rm -f "$READY"
xvfb-run -a -s "-screen 0 1600x1000x24 -noreset" bash -c '
  HOME="$1" DSPH_PLUGIN="$2" DSPH_OPEN="$3" DSPH_READY="$4" paraview --script=.ci/pvgui.py \
    >"$1/pvgui.log" 2>&1 &
  pid=$!
  for _ in $(seq 1 240); do [ -s "$4" ] && break; sleep 0.5; done
  sleep 3
  xwd -root -silent -display "$DISPLAY" -out "$1/gui.xwd"
  kill "$pid"
  [ -s "$4" ] || { echo "paraview_check: FAIL: the GUI did not show the plugin'"'"'s reader" >&2; exit 1; }
' _ "$OUT" "$PLUGIN" "$DAM/CaseDambreak.xml" "$READY"
pvpython .ci/xwd2png.py "$OUT/gui.xwd" "$GUI_PNG"
echo "GUI screenshot with the plugin: $GUI_PNG"
