"""A private pybullet client per world, and a quiet import of pybullet.

pybullet prints its build time to stderr when imported, and pybullet_utils' BulletClient
makes the C library print ``argv[0]=`` to stdout on connect, which would corrupt ``--json``
output. This module imports pybullet with stderr silenced and connects without options.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import os
import sys

__all__ = ["PhysicsClient", "pybullet"]


@contextlib.contextmanager
def _silenced_fd(fd: int):
    try:
        saved = os.dup(fd)
    except OSError:  # no such descriptor (embedded interpreters): nothing to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            sys.stderr.flush()
            os.dup2(null.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


with _silenced_fd(2):
    import pybullet


class PhysicsClient:
    """pybullet's functions bound to one DIRECT-mode physics server.

    ``client.stepSimulation()`` is ``pybullet.stepSimulation(physicsClientId=client.id)``, as
    pybullet_utils' BulletClient does it, so no code touches the global default client.
    """

    def __init__(self) -> None:
        self.id = pybullet.connect(pybullet.DIRECT)
        if self.id < 0:
            raise RuntimeError("pybullet could not start a physics server")

    def __getattr__(self, name: str):
        attr = getattr(pybullet, name)
        if inspect.isbuiltin(attr):
            attr = functools.partial(attr, physicsClientId=self.id)
            # Kept, so the next lookup skips this method: a game makes millions of calls.
            self.__dict__[name] = attr
        return attr

    def disconnect(self) -> None:
        """Shut the physics server down."""
        if self.id >= 0:
            pybullet.disconnect(physicsClientId=self.id)
            self.id = -1
            # pybullet reuses a freed id: bound functions must not reach the next server.
            for name in [k for k, v in self.__dict__.items() if isinstance(v, functools.partial)]:
                del self.__dict__[name]
