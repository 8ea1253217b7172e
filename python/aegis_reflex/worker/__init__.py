"""The worker the ``aegis`` runner starts: ``python -m aegis_reflex.worker``.

The runner owns this process. It speaks length-prefixed msgpack over the
process's stdin and stdout (:mod:`aegis_reflex.worker.protocol`), and hosts the
runner's Python-side backends for one runner thread: the LIBERO environment
(:mod:`aegis_reflex.worker.libero_env`) and LeRobot policies
(:mod:`aegis_reflex.worker.lerobot_policy`). Nothing is unpickled and nothing
listens on a port; anything the libraries print goes to stderr, which the runner
writes to the run's ``workers/`` log.
"""

from .protocol import PROTOCOL, pack, read_frame, serve, unpack, write_frame

__all__ = ["PROTOCOL", "pack", "read_frame", "serve", "unpack", "write_frame"]
