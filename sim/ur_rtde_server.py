"""The RTDE server of the emulated controller (port 30004): one session per client connection, recipes, streaming.
"""

from __future__ import annotations

import select
import socket
import threading
from typing import TYPE_CHECKING, Any


from sim import rtde_protocol as rp

if TYPE_CHECKING:
    from sim.ur_controller import Emulator


class _Conn:
    """A client socket with a send buffer, so the cycle thread never blocks on a slow reader."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._out = bytearray()
        self._lock = threading.Lock()
        self.closed = False

    def send(self, data: bytes, block: bool = True) -> None:
        with self._lock:
            if self.closed:
                return
            self._out += data
            while self._out:
                try:
                    n = self.sock.send(self._out, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    if not block:
                        if len(self._out) > 1 << 20:  # a client that stopped reading for seconds
                            self.close()
                        return
                    select.select([], [self.sock], [], 0.5)
                    continue
                except OSError:
                    self.close()
                    return
                del self._out[:n]

    def close(self) -> None:
        self.closed = True
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()


class RTDESession:
    """One RTDE client connection: its protocol version, recipes and streaming state."""

    def __init__(self, emu: "Emulator", sock: socket.socket, peer: tuple) -> None:
        self.emu, self.ctl, self.conn, self.peer = emu, emu.ctl, _Conn(sock), peer
        self.protocol_version = 1
        self.output: rp.Recipe | None = None
        self.inputs: dict[int, rp.Recipe] = {}
        self.started = False
        self.every = 1  #: send on every n-th controller cycle

    def run(self) -> None:
        reader = rp.PackageReader()
        try:
            while True:
                data = self.conn.sock.recv(65536)
                if not data:
                    break
                for ptype, payload in reader.feed(data):
                    if not self.emu.rtde_silent:
                        self.handle(ptype, payload)
        except (OSError, ValueError) as exc:
            self.ctl.log("rtde_error", peer=str(self.peer), error=str(exc))
        finally:
            self.close()

    def reply(self, ptype: int, payload: bytes = b"") -> None:
        self.conn.send(rp.package(ptype, payload))

    def handle(self, ptype: int, payload: bytes) -> None:
        ctl = self.ctl
        if ptype == rp.REQUEST_PROTOCOL_VERSION:
            version = int.from_bytes(payload[:2], "big") if len(payload) >= 2 else 1
            accepted = version in (1, 2)
            if accepted:
                self.protocol_version = version
            self.reply(ptype, bytes([int(accepted)]))
        elif ptype == rp.GET_URCONTROL_VERSION:
            self.reply(ptype, b"".join(int(v).to_bytes(4, "big") for v in ctl.spec.version))
        elif ptype == rp.CONTROL_PACKAGE_SETUP_OUTPUTS:
            freq, names = rp.parse_setup_outputs(payload, self.protocol_version)
            types = [rp.output_type(n, ctl.spec.version) for n in names]
            ok = bool(names) and rp.NOT_FOUND not in types and 0 < freq
            recipe = rp.Recipe(1 if ok else 0, names, types, min(freq, ctl.frequency))
            if ok:
                self.output = recipe
                self.every = max(1, round(ctl.frequency / recipe.frequency))
            with ctl.lock:
                ctl.log("rtde_outputs", peer=str(self.peer), names=names, frequency=freq, ok=ok,
                        not_found=[n for n, t in zip(names, types) if t == rp.NOT_FOUND])
            self.reply(ptype, rp.recipe_reply(recipe, self.protocol_version))
        elif ptype == rp.CONTROL_PACKAGE_SETUP_INPUTS:
            names = rp.split_names(payload)
            with ctl.lock:
                types = []
                for n in names:
                    t = rp.input_type(n)
                    owner = self.emu.input_owner.get(n)
                    types.append(rp.IN_USE if t != rp.NOT_FOUND and owner not in (None, self) else t)
                ok = bool(names) and rp.NOT_FOUND not in types and rp.IN_USE not in types
                recipe = rp.Recipe(len(self.inputs) + 1 if ok else 0, names, types)
                if ok:
                    self.inputs[recipe.recipe_id] = recipe
                    for n in names:
                        self.emu.input_owner[n] = self
                else:
                    ctl.log("rtde_inputs_refused", names=names, types=types)
            self.reply(ptype, rp.recipe_reply(recipe, self.protocol_version))
        elif ptype == rp.CONTROL_PACKAGE_START:
            self.started = True
            self.reply(ptype, b"\x01")
        elif ptype == rp.CONTROL_PACKAGE_PAUSE:
            self.started = False
            self.reply(ptype, b"\x01")
        elif ptype == rp.DATA_PACKAGE:
            recipe = self.inputs.get(payload[0]) if payload else None
            if recipe is None or len(payload) - 1 != recipe.size:
                with ctl.lock:
                    ctl.log("rtde_bad_input", recipe=payload[0] if payload else None, size=len(payload))
                return
            values = recipe.unpack(payload[1:])
            with ctl.lock:
                ctl.write_inputs(values)
        elif ptype == rp.TEXT_MESSAGE:
            with ctl.lock:
                ctl.log("rtde_text", text=payload[1 : 1 + payload[0]].decode(errors="replace") if payload else "")

    def stream(self, snap: dict[str, Any]) -> None:
        """Called by the cycle thread with the lock held: queue one output package if due."""
        if not self.started or self.output is None or self.ctl.tick % self.every:
            return
        values = [self.ctl.value(n, snap) for n in self.output.names]
        self.conn.send(rp.package(rp.DATA_PACKAGE, bytes([self.output.recipe_id]) + self.output.pack(values)),
                       block=False)

    def close(self) -> None:
        self.conn.close()
        with self.ctl.lock:
            for n in [n for n, owner in self.emu.input_owner.items() if owner is self]:
                del self.emu.input_owner[n]
            if self in self.emu.sessions:
                self.emu.sessions.remove(self)
                self.ctl.log("rtde_disconnected", peer=str(self.peer))
