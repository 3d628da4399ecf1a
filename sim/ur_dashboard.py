"""The dashboard server's text commands (port 29999), answered from the emulated controller's state.
"""

from __future__ import annotations

import os


from sim.ur_script import Controller, IDLE, NORMAL, PAUSED, PLAYING, POWER_OFF, ROBOT_MODES, RUNNING, SAFETY_MODES, STOPPED


def dashboard_reply(ctl: Controller, line: str) -> tuple[str, bool]:
    """Answer one dashboard command as PolyScope does; returns (reply, close connection)."""
    cmd = line.strip()
    low = cmd.lower()
    e = ctl.spec.e_series
    local = e and not ctl.remote_control
    if low == "quit":
        return "Disconnected", True
    if low == "polyscopeversion":
        return ctl.spec.polyscope, False
    if low == "get serial number" and e:
        return "20205500" + "%04d" % (os.getpid() % 10000), False
    if low == "get robot model":
        return ctl.spec.robot_model, False
    if low == "is in remote control" and e:
        return ("true" if ctl.remote_control else "false"), False
    if low == "robotmode":
        return "Robotmode: " + ROBOT_MODES.get(ctl.robot_mode, "UNKNOWN"), False
    if low in ("safetymode", "safetystatus"):
        return ("Safetymode: " if low == "safetymode" else "Safetystatus: ") + SAFETY_MODES[ctl.safety_mode], False
    if low == "programstate":
        return f"{ {STOPPED: 'STOPPED', PLAYING: 'PLAYING', PAUSED: 'PAUSED'}[ctl.runtime_state]} " \
               f"{ctl.program or '<unnamed>'}", False
    if low == "running":
        return "Program running: " + ("true" if ctl.runtime_state == PLAYING else "false"), False
    if low == "get loaded program":
        return ("Loaded program: " + ctl.program) if ctl.program else "No program loaded", False
    if low == "isprogramsaved":
        return "true " + (ctl.program or "<unnamed>"), False
    if low in ("close popup", "close safety popup"):
        return ("closing safety popup" if "safety" in low else "closing popup"), False
    if low.startswith("popup "):
        return "showing popup", False
    if low.startswith("addtolog "):
        return "Added log message", False
    if low == "get operational mode" and e:
        return "NONE", False
    if low == "unlock protective stop":
        return ctl.unlock_protective_stop(), False
    if low == "restart safety":
        if ctl.safety_mode in (1, 2):
            return "Restarting safety", False
        ctl.safety_mode, ctl.robot_mode = NORMAL, POWER_OFF
        ctl.stop_program("restart safety")
        return "Restarting safety", False
    # Commands that operate the robot are refused in local control (e-Series).
    if local and low.split(" ")[0] in ("power", "brake", "play", "pause", "stop", "load", "shutdown"):
        return "Command is not allowed due to safety reasons", False
    if low == "power on":
        if ctl.robot_mode == POWER_OFF and ctl.safety_mode == NORMAL:
            ctl.robot_mode = IDLE
        return "Powering on", False
    if low == "power off":
        ctl.stop_program("power off")
        ctl.robot_mode = POWER_OFF
        return "Powering off", False
    if low == "brake release":
        if ctl.robot_mode in (IDLE, 4):
            ctl.robot_mode = RUNNING
        return "Brake releasing", False
    if low == "stop":
        if ctl.runtime_state == STOPPED:
            return "Failed to execute: stop", False
        ctl.stop_program("dashboard stop")
        return "Stopped", False
    if low == "pause":
        if ctl.runtime_state != PLAYING:
            return "Failed to execute: pause", False
        ctl.runtime_state = PAUSED
        ctl.plant.stop()
        return "Pausing program", False
    if low == "play":
        if ctl.runtime_state == PAUSED and ctl.motion_allowed:
            ctl.runtime_state = PLAYING
            ctl.executing = False
            ctl.log("program_resumed")
            return "Starting program", False
        return "Failed to execute: play", False
    if low.startswith("load "):
        name = cmd[5:].strip()
        if not name.endswith(".urp"):
            return f"File not found: {name}", False
        ctl.program = name
        return f"Loading program: {name}", False
    if low == "shutdown":
        return "Shutting down", True
    return f"could not understand: '{cmd}'", False
