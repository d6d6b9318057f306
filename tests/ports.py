"""A free port on localhost for the tests' servers: UDP for the soccer server's stand-ins,
TCP for JAX's coordination service."""

import socket


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port no socket of `kind` holds now (the OS picks it; the socket is closed again)."""
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("localhost", 0))
        return sock.getsockname()[1]
