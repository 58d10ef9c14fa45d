"""The ParaView GUI with the dsph-post reader plugin: ``paraview --script=.ci/pvgui.py``.

Environment: DSPH_PLUGIN (the plugin, ``dsph-post paraview --plugin-path``), DSPH_OPEN (the
file to open: a Part_XXXX.bi4, a case XML or a manifest.json), DSPH_ARRAY (the array to
colour by, default Press), DSPH_READY (a file written when the view is ready). Loads the plugin as Tools > Manage Plugins does, opens the file
with its reader, colours it by DSPH_ARRAY and shows the last part, in the GUI's own view; then
writes DSPH_READY so a caller can take a screenshot of the screen (.ci/paraview_check.sh).
"""

import inspect
import os

# Debian 12's ParaView 5.11.0 (Python 3.11): see .ci/pvplugin.py.
if not hasattr(inspect, "getargspec"):
    inspect.getargspec = inspect.getfullargspec

from paraview.simple import (  # noqa: E402
    ColorBy,
    GetActiveViewOrCreate,
    GetScalarBar,
    GetTimeKeeper,
    LoadPlugin,
    Render,
    ResetCamera,
    SetActiveSource,
    Show,
)

ns = globals()
LoadPlugin(os.environ["DSPH_PLUGIN"], ns=ns)
reader = ns["DualSPHysicsRunReader"](
    registrationName=os.path.basename(os.environ["DSPH_OPEN"]), FileName=os.environ["DSPH_OPEN"]
)
SetActiveSource(reader)
view = GetActiveViewOrCreate("RenderView")
display = Show(reader, view)
display.SetRepresentationType("Points")
display.PointSize = 3
array = os.environ.get("DSPH_ARRAY", "Press")
ColorBy(display, ("POINTS", array))
display.RescaleTransferFunctionToDataRange(True, False)
display.SetScalarBarVisibility(view, True)
GetScalarBar(display.LookupTable, view).Title = array
view.CameraPosition = [0.8, -2.2, 1.3]
view.CameraFocalPoint = [0.8, 0.33, 0.15]
view.CameraViewUp = [0.0, 0.0, 1.0]
ResetCamera(view)
Render(view)
# The last part. (Setting GetAnimationScene().AnimationTime, or calling its
# UpdateAnimationUsingDataTimeSteps(), from a --script hung this GUI under Xvfb; the time
# keeper does not.)
GetTimeKeeper().Time = reader.TimestepValues[-1]
Render(view)
if os.environ.get("DSPH_READY"):  # the GUI's print goes to its own Python shell
    with open(os.environ["DSPH_READY"], "w", encoding="utf-8") as fh:
        fh.write(f"{reader.TimestepValues[-1]!r}\n")
