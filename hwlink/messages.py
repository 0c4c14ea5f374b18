"""Protocol-neutral messages exchanged between the link and the rest of rovlog.

Both VideoRay protocols are translated to and from these by :mod:`hwlink.protocols`.
Units are SI unless the name says otherwise; times are integer nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ThrusterCommand:
    """Thruster and accessory command as sent to the vehicle.

    ``port`` and ``starboard`` are normalised to −1…1, positive pushes the vehicle forward.
    ``vertical`` is −1…1, positive pushes the vehicle *down* (z down, as in the camera and NED
    frames). ``lights`` is 0…1. On the wire, 1.0 is 100 % (PRO 4) or current magnitude 220 (PRO 3).
    """

    port: float = 0.0
    starboard: float = 0.0
    vertical: float = 0.0
    lights: float = 0.0
    camera_tilt_deg: float = 0.0

    def clamped(self) -> ThrusterCommand:
        def c(v: float, lo: float, hi: float) -> float:
            return lo if v < lo else hi if v > hi else v

        return ThrusterCommand(
            port=c(self.port, -1.0, 1.0),
            starboard=c(self.starboard, -1.0, 1.0),
            vertical=c(self.vertical, -1.0, 1.0),
            lights=c(self.lights, 0.0, 1.0),
            camera_tilt_deg=c(self.camera_tilt_deg, -90.0, 90.0),
        )


STOP = ThrusterCommand()


@dataclass(frozen=True, slots=True)
class Telemetry:
    """One decoded vehicle reply. Fields a protocol does not carry are ``None``.

    heading_deg: compass heading 0…360, clockwise from magnetic north.
    pitch_deg, roll_deg: degrees, as the vehicle reports them (PRO 4 only).
    depth_m: depth below the surface in metres (from pressure, fresh water unless configured).
    pressure_mbar: gauge pressure in millibar.
    water_temp_c: water temperature, °C (PRO 4 only).
    tether_voltage_v: tether voltage at the vehicle, volts (PRO 4 full CSR read only).
    """

    heading_deg: float | None = None
    pitch_deg: float | None = None
    roll_deg: float | None = None
    depth_m: float | None = None
    pressure_mbar: float | None = None
    water_temp_c: float | None = None
    tether_voltage_v: float | None = None
    humidity_pct: float | None = None
    power_available_pct: float | None = None
