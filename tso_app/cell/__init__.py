"""The cell wing: config -> typed settings -> built cells. Every assembler lives here:
``session.build_session`` (the app's session on any drivers), the replay, calibration,
training and bench cells, and the settings of each driver kind (``drivers``, a map keyed by
driver name). ``basics`` holds the shared pieces (joint limits, the arm spec, the planner);
``twin`` the twin; ``calibration`` the calibration file as this cell needs it.

The config stops here: what the cell builds (``tso_app.runtime``, ``tso_app.motion``,
``hardware``, ``policies``) never sees the schema. ``from tso_app import cell`` gives the
settings builders of those four files by name (``cell.make_twin``, ``cell.robot_settings``);
the assemblers are imported from their own files.
"""

from tso_app.cell.basics import *  # noqa: F401,F403
from tso_app.cell.calibration import *  # noqa: F401,F403
from tso_app.cell.drivers import *  # noqa: F401,F403
from tso_app.cell.twin import *  # noqa: F401,F403
