"""A UR e-Series controller emulator backed by the MuJoCo twin, for the real ur-rtde client.

It serves what ur-rtde 1.6.5 talks to: RTDE on 30004 (``rtde``), the dashboard on 29999
(``dashboard``) and the script port 30003, where the client's control program is "run" by
carrying out its register protocol (``script``) on the twin's UR5e (``arm``, ``reference``,
``controller``). Faults (``faults``) come from real twin contacts or from the side channel
(``side_channel``). It runs in its own process (``launcher.start_emulator``).
"""

from hardware.sim.ur_controller.launcher import EmulatorError, EmulatorHandle, EmulatorPortsBusy, start_emulator
from hardware.sim.ur_controller.settings import EmulatorSettings, Ports
from hardware.sim.ur_controller.side_channel import SideChannel, SideChannelError, mirror_world

__all__ = [
    "EmulatorError",
    "EmulatorHandle",
    "EmulatorPortsBusy",
    "EmulatorSettings",
    "Ports",
    "SideChannel",
    "SideChannelError",
    "mirror_world",
    "start_emulator",
]
