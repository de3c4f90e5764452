"""A gamepad through SDL 2 (pysdl2 + pysdl2-dll): raw axes and buttons -> shaped ``Sticks``.

SDL runs headless (no window is needed for joysticks), so the tests drive this
very code with an SDL virtual joystick (``SDL_JoystickAttachVirtual``).
A device that disappears (unplugged, battery, radio) reads as ``connected=False``
from then on; the live input treats it like a released deadman.
"""

import ctypes
import os
import warnings

from .sticks import Sticks, shape_axis


class GamepadError(RuntimeError):
    """No usable gamepad; the message says what SDL sees and what to do."""


def sdl():
    """The sdl2 module, initialised for joysticks (idempotent)."""
    os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # "using SDL2 binaries from pysdl2-dll"
        import sdl2
    if sdl2.SDL_WasInit(sdl2.SDL_INIT_JOYSTICK) == 0:
        if sdl2.SDL_InitSubSystem(sdl2.SDL_INIT_JOYSTICK) != 0:
            raise GamepadError(f"SDL could not start its joystick support: "
                               f"{sdl2.SDL_GetError().decode(errors='replace')}")
    return sdl2


class Gamepad:
    """The ``index``-th joystick SDL sees, read through a StickProfile."""

    def __init__(self, profile, index=0):
        self.sdl = s = sdl()
        self.profile = profile
        s.SDL_JoystickUpdate()
        count = s.SDL_NumJoysticks()
        if count <= index:
            raise GamepadError(f"no gamepad at index {index}: SDL sees {count} joystick(s); "
                               "plug one in, or fly with --input keyboard")
        self.joystick = s.SDL_JoystickOpen(index)
        if not self.joystick:
            raise GamepadError(f"cannot open gamepad {index}: "
                               f"{s.SDL_GetError().decode(errors='replace')}")
        self.instance = s.SDL_JoystickInstanceID(self.joystick)
        self.name = (s.SDL_JoystickName(self.joystick) or b"?").decode(errors="replace")
        axes, buttons = s.SDL_JoystickNumAxes(self.joystick), s.SDL_JoystickNumButtons(self.joystick)
        for field in ("roll", "pitch", "yaw", "throttle"):
            i = getattr(profile, field).index
            if i >= axes:
                raise GamepadError(f"profile {field}.index = {i}, but {self.name!r} has "
                                   f"{axes} axes (0..{axes - 1})")
        for field in ("deadman_button", "takeoff_button", "land_button"):
            b = getattr(profile, field)
            if b >= buttons:
                raise GamepadError(f"profile {field} = {b}, but {self.name!r} has {buttons} "
                                   "buttons")
        self.lost = False
        self._event = s.SDL_Event()

    def _axis(self, field):
        a = getattr(self.profile, field)
        return shape_axis(self.sdl.SDL_JoystickGetAxis(self.joystick, a.index) / 32767.0, a)

    def read(self, flight_time=None):
        """The sticks now (never blocks). ``connected`` goes False for good once lost.
        ``flight_time`` is unused here (a scripted source may follow it)."""
        s = self.sdl
        while s.SDL_PollEvent(ctypes.byref(self._event)):
            if self._event.type == s.SDL_JOYDEVICEREMOVED and \
                    self._event.jdevice.which == self.instance:
                self.lost = True
        s.SDL_JoystickUpdate()
        if self.lost or not s.SDL_JoystickGetAttached(self.joystick):
            self.lost = True
            return Sticks(connected=False)
        deadman = self.profile.deadman_button < 0 or self._button(self.profile.deadman_button)
        return Sticks(roll=self._axis("roll"), pitch=self._axis("pitch"), yaw=self._axis("yaw"),
                      throttle=self._axis("throttle"), deadman=deadman,
                      takeoff=self._button(self.profile.takeoff_button),
                      land=self._button(self.profile.land_button))

    def _button(self, index):
        return index >= 0 and bool(self.sdl.SDL_JoystickGetButton(self.joystick, index))

    def close(self):
        if self.joystick and not self.lost:
            self.sdl.SDL_JoystickClose(self.joystick)
        self.joystick = None
