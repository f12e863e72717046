"""CurveZMQ security for protocol sockets, through pyzmq's ``zmq.auth``.

CurveZMQ (ZeroMQ RFC 26, Curve25519 + XSalsa20-Poly1305) encrypts and
authenticates every frame of a connection. Each process has a key pair;
``railcosim keys generate NAME`` writes one as two files (the pyzmq/czmq
certificate format)::

    NAME.key          the public key: give it to the peers
    NAME.key_secret   public + secret key: stays on its host (mode 0600)

* A **server** (:class:`CurveServer`) uses its own ``.key_secret`` and a
  directory of the public ``*.key`` files of the masters it accepts. A ZAP
  authenticator thread (:class:`zmq.auth.thread.ThreadAuthenticator`,
  ``configure_curve(domain="*", location=dir)``) admits only those keys; a
  refused client is logged (WARNING, with its key and address) and its
  handshake fails, so it never reaches the server loop.
* A **master** (:class:`CurveClient`) uses its own ``.key_secret`` and the
  server's public ``.key``: a wrong server key makes the handshake fail (the
  client cannot prove it talks to the right server, the server cannot
  decrypt the client's hello), reported by :class:`~railcosim.protocol.client.SolverClient`
  as "authentication failed or server unreachable".

Both are ``security`` hooks of :mod:`railcosim.protocol.transport` (callables applied
to a socket before bind/connect); :class:`CurveServer` also has ``close()``,
which :class:`~railcosim.protocol.server.SolverServer` calls to stop its authenticator.

IP filtering: pyzmq's ``Authenticator.allow()``/``deny()`` compare the peer
address as an exact string (no CIDR ranges, no host names), so this module
does not offer them; restrict addresses with a firewall and rely on the keys.

The click helpers at the end give every command the same options:
``--curve-secret-key``/``--curve-clients-dir`` for servers and
``--curve-secret-key``/``--curve-server-key`` for masters.
"""

from __future__ import annotations

import datetime
import logging
import os
import secrets
import stat
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click
import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator
from zmq.utils import z85

from .logsafe import printable

__all__ = [
    "CurveClient",
    "CurveServer",
    "KeyPair",
    "SecurityConfigError",
    "client_security",
    "client_security_options",
    "generate_keys",
    "keys_command",
    "load_client_keys",
    "load_key_pair",
    "load_public_key",
    "parse_server_keys",
    "server_security",
    "server_security_options",
    "with_client_security_options",
]

log = logging.getLogger(__name__)

PUBLIC_SUFFIX = ".key"
SECRET_SUFFIX = ".key_secret"
_Z85_KEY_LEN = 40  # a 32-byte Curve25519 key in Z85 text


class SecurityConfigError(ValueError):
    """A key file or key directory that cannot be used; the message names it."""


@dataclass(frozen=True)
class KeyPair:
    """A Curve25519 key pair as Z85 text (40 ASCII bytes each)."""

    public: bytes
    secret: bytes

    def __repr__(self) -> str:  # never print a secret key into a log
        return f"KeyPair(public={self.public.decode()!r}, secret=<hidden>)"


# ---- key files -------------------------------------------------------------------


def generate_keys(name: str, directory: str | Path, *, force: bool = False) -> tuple[Path, Path]:
    """Write ``directory/name.key`` and ``directory/name.key_secret``; return both paths.

    The secret file is created readable by its owner only, and is never anything
    else: created with mode 0600 and O_EXCL (not written with the umask's mode
    and narrowed afterwards, which leaves a moment in which anyone may open it
    and keep reading), under a temporary name when it replaces a key. Existing
    files are kept unless ``force``: overwriting a key silently would lock out
    every peer that has the old public key. The files are pyzmq's certificate
    format (``zmq.auth.load_certificate`` reads them).
    """
    if not name or "/" in name or name.startswith("."):
        raise SecurityConfigError(f"key name must be a plain file name, got {name!r}")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    public, secret = d / f"{name}{PUBLIC_SUFFIX}", d / f"{name}{SECRET_SUFFIX}"
    existing = [str(p) for p in (public, secret) if p.exists()]
    if existing and not force:
        raise SecurityConfigError(f"key file(s) {existing} exist; pass --force to replace them")
    pub, sec = zmq.curve_keypair()
    now = datetime.datetime.now()
    try:
        _create(secret, _certificate(_SECRET_BANNER.format(now), pub, sec), replace=force,
                mode=0o600)
        _create(public, _certificate(_PUBLIC_BANNER.format(now), pub), replace=force)
    except FileExistsError as exc:  # appeared since the check above: still not ours to replace
        raise SecurityConfigError(
            f"key file {exc.filename!r} exists; pass --force to replace it") from None
    return public, secret


_PUBLIC_BANNER = """#   ****  Generated on {0} by railcosim keys generate  ****
#   ZeroMQ CURVE Public Certificate
#   Exchange securely, or use a secure mechanism to verify the contents
#   of this file after exchange. Store public certificates in your home
#   directory, in the .curve subdirectory.

"""

_SECRET_BANNER = """#   ****  Generated on {0} by railcosim keys generate  ****
#   ZeroMQ CURVE **Secret** Certificate
#   DO NOT PROVIDE THIS FILE TO OTHER USERS nor change its permissions.

"""


def _certificate(banner: str, public: bytes, secret: bytes | None = None) -> bytes:
    """A key file in pyzmq's (czmq's) certificate format."""
    text = f'{banner}metadata\ncurve\n    public-key = "{public.decode()}"\n'
    if secret is not None:
        text += f'    secret-key = "{secret.decode()}"\n'
    return text.encode()


def _create(path: Path, data: bytes, *, replace: bool, mode: int | None = None) -> None:
    """Create ``path`` holding ``data``, with O_EXCL (never an existing file, never through a
    link planted there); with ``replace``, under a fresh name renamed over ``path``.
    ``mode``: the file's exact mode from its creation on (the umask may only narrow a
    creation mode, so it is set once more on the open file: a secret the owner could not
    read is no use either); None: 0o644 less the umask, as for any file."""
    target = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp") if replace else path
    fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644 if mode is None else mode)
    try:
        with os.fdopen(fd, "wb") as f:  # closes fd, also on error
            if mode is not None:
                os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        target.unlink(missing_ok=True)
        raise
    if replace:
        os.replace(target, path)


def _read(path: str | Path) -> tuple[bytes, bytes | None]:
    p = Path(path)
    if not p.is_file():
        raise SecurityConfigError(f"CURVE key file {str(p)!r} does not exist")
    try:
        public, secret = zmq.auth.load_certificate(str(p))
    except (OSError, ValueError) as exc:
        raise SecurityConfigError(f"CURVE key file {str(p)!r} is unreadable: {exc}") from exc
    for what, key in (("public", public), ("secret", secret)):
        if key is not None and len(key) != _Z85_KEY_LEN:
            raise SecurityConfigError(
                f"CURVE key file {str(p)!r}: {what} key is not a {_Z85_KEY_LEN}-char Z85 key"
            )
    return public, secret


def load_public_key(path: str | Path) -> bytes:
    """The public key of a ``.key`` (or ``.key_secret``) file."""
    return _read(path)[0]


def load_key_pair(path: str | Path) -> KeyPair:
    """The key pair of a ``.key_secret`` file (a ``.key`` file has no secret: error)."""
    public, secret = _read(path)
    if secret is None:
        raise SecurityConfigError(
            f"CURVE key file {str(path)!r} holds no secret key: give the {SECRET_SUFFIX} file"
        )
    mode = Path(path).stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("secret key file %s is readable by others (mode %o)", path, mode & 0o777)
    return KeyPair(public, secret)


def load_client_keys(directory: str | Path) -> dict[bytes, bool]:
    """The public keys of every ``*.key`` file in ``directory`` (at least one)."""
    d = Path(directory)
    if not d.is_dir():
        raise SecurityConfigError(f"CURVE clients directory {str(d)!r} does not exist")
    files = sorted(d.glob(f"*{PUBLIC_SUFFIX}"))
    if not files:
        raise SecurityConfigError(
            f"CURVE clients directory {str(d)!r} holds no *{PUBLIC_SUFFIX} file: "
            "no master could connect"
        )
    return {load_public_key(f): True for f in files}


# ---- socket hooks --------------------------------------------------------------------


class _LoggingAuthenticator(ThreadAuthenticator):
    """ThreadAuthenticator that logs every refused CURVE client at WARNING.

    pyzmq logs refusals at DEBUG only; an operator needs to see them. The
    peer address is remembered from the ZAP request (frame 3, RFC 27) so the
    refusal names it.
    """

    _peer = "?"

    async def handle_zap_message(self, msg: list[bytes]) -> None:
        self._peer = printable(msg[3].decode("utf-8", "replace")) if len(msg) > 3 else "?"
        await super().handle_zap_message(msg)

    async def _authenticate_curve(self, domain: str, client_key: bytes) -> tuple[bool, bytes]:
        allowed, reason = await super()._authenticate_curve(domain, client_key)
        if not allowed:
            log.warning(
                "refused CURVE client %s from %s: %s (its public key is not in the "
                "clients directory)",
                z85.encode(client_key).decode(),
                self._peer,
                printable(reason.decode("utf-8", "replace")),
            )
        return allowed, reason


class CurveServer:
    """Server-side hook: CURVE server keys + a ZAP authenticator for ``clients_dir``.

    The authenticator runs in the socket's context (one per context: ZAP is
    bound to ``inproc://zeromq.zap.01``) from the first socket it is applied
    to until :meth:`close`.
    """

    def __init__(self, secret_key_file: str | Path, clients_dir: str | Path):
        self.keys = load_key_pair(secret_key_file)
        self.clients_dir = Path(clients_dir)
        self.n_clients = len(load_client_keys(self.clients_dir))
        self._auth: _LoggingAuthenticator | None = None

    def __call__(self, sock: zmq.Socket) -> None:
        if self._auth is None:
            auth = _LoggingAuthenticator(sock.context, log=logging.getLogger("zmq.auth"))
            try:
                auth.start()
            except zmq.ZMQError as exc:
                raise SecurityConfigError(
                    f"cannot start the ZAP authenticator ({exc}): another one runs in this "
                    "zmq.Context; give each secured server its own context"
                ) from exc
            auth.configure_curve(domain="*", location=str(self.clients_dir))
            self._auth = auth
            log.info(
                "CURVE on: server key %s, %d allowed client key(s) in %s",
                self.keys.public.decode(),
                self.n_clients,
                self.clients_dir,
            )
        sock.setsockopt(zmq.CURVE_SERVER, 1)
        sock.setsockopt(zmq.CURVE_PUBLICKEY, self.keys.public)
        sock.setsockopt(zmq.CURVE_SECRETKEY, self.keys.secret)

    def close(self) -> None:
        """Stop the authenticator (after the server socket is closed)."""
        if self._auth is not None:
            self._auth.stop()
            self._auth = None


class CurveClient:
    """Client-side hook: this client's key pair and the server's public key."""

    def __init__(self, secret_key_file: str | Path, server_key_file: str | Path):
        self.keys = load_key_pair(secret_key_file)
        self.server_key = load_public_key(server_key_file)

    def __call__(self, sock: zmq.Socket) -> None:
        sock.setsockopt(zmq.CURVE_SERVERKEY, self.server_key)
        sock.setsockopt(zmq.CURVE_PUBLICKEY, self.keys.public)
        sock.setsockopt(zmq.CURVE_SECRETKEY, self.keys.secret)


# ---- command-line options ------------------------------------------------------------

_KEY_FILE = click.Path(dir_okay=False, path_type=Path)


def server_security_options() -> list[click.Parameter]:
    """``--curve-secret-key`` and ``--curve-clients-dir`` for a serve command."""
    return [
        click.Option(
            ["--curve-secret-key"],
            type=_KEY_FILE,
            default=None,
            help="CURVE: this server's NAME.key_secret (enables encryption; needs "
            "--curve-clients-dir).",
        ),
        click.Option(
            ["--curve-clients-dir"],
            type=click.Path(file_okay=False, path_type=Path),
            default=None,
            help="CURVE: directory of the public NAME.key files of the masters allowed in.",
        ),
    ]


def server_security(secret_key: Path | None, clients_dir: Path | None) -> CurveServer | None:
    """The server hook for the options (None: no security); usage errors name the option."""
    if secret_key is None and clients_dir is None:
        return None
    if secret_key is None or clients_dir is None:
        raise click.UsageError("--curve-secret-key and --curve-clients-dir go together")
    try:
        return CurveServer(secret_key, clients_dir)
    except SecurityConfigError as exc:
        raise click.UsageError(str(exc)) from exc


def client_security_options() -> list[Callable[[Any], Any]]:
    """Decorators adding ``--curve-secret-key`` and ``--curve-server-key`` to a master command."""
    return [
        click.option(
            "--curve-secret-key",
            type=_KEY_FILE,
            default=None,
            help="CURVE: this master's NAME.key_secret (needs --curve-server-key).",
        ),
        click.option(
            "--curve-server-key",
            "curve_server_keys",
            multiple=True,
            metavar="[NAME=]FILE",
            help="CURVE: a server's public NAME.key; NAME=FILE for one server, FILE for "
            "every server without its own (repeatable).",
        ),
    ]


def with_client_security_options(f: Any) -> Any:
    """A master command decorated with :func:`client_security_options`, in their order."""
    for deco in reversed(client_security_options()):
        f = deco(f)
    return f


def parse_server_keys(values: Iterable[str], names: Sequence[str]) -> dict[str, Path]:
    """Map each server name to its public key file from ``[NAME=]FILE`` values.

    ``NAME=FILE`` applies to the server ``NAME`` (one of ``names``), a bare
    ``FILE`` to every server without its own; every server must end up with one.
    """
    default: Path | None = None
    own: dict[str, Path] = {}
    for value in values:
        name, sep, rest = value.partition("=")
        if sep and name in names:
            own[name] = Path(rest)
        elif sep and name.isidentifier():
            raise click.BadParameter(
                f"{value!r}: unknown server {name!r}; servers: {list(names)}",
                param_hint="--curve-server-key",
            )
        elif default is None:
            default = Path(value)
        else:
            raise click.BadParameter(
                "more than one key without NAME=; name the server of each",
                param_hint="--curve-server-key",
            )
    out = {}
    for name in names:
        key = own.get(name, default)
        if key is None:
            raise click.BadParameter(f"no key for server {name!r}", param_hint="--curve-server-key")
        out[name] = key
    return out


def client_security(
    secret_key: Path | None, server_keys: Sequence[str], names: Sequence[str]
) -> Mapping[str, CurveClient | None]:
    """Per-server client hooks for the options (all None: no security)."""
    if secret_key is None and not server_keys:
        return dict.fromkeys(names)
    if secret_key is None or not server_keys:
        raise click.UsageError("--curve-secret-key and --curve-server-key go together")
    files = parse_server_keys(server_keys, names)
    try:
        return {name: CurveClient(secret_key, files[name]) for name in names}
    except SecurityConfigError as exc:
        raise click.UsageError(str(exc)) from exc


@click.group("keys")
def keys_command() -> None:
    """CurveZMQ key pairs for secured servers and masters."""


@keys_command.command("generate")
@click.argument("name")
@click.option(
    "--dir",
    "directory",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("."),
    show_default=True,
    help="Where to write NAME.key and NAME.key_secret.",
)
@click.option("--force", is_flag=True, help="Replace existing key files.")
def generate_command(name: str, directory: Path, force: bool) -> None:
    """Write the key pair NAME.key (public: give it to peers) and NAME.key_secret (keep)."""
    try:
        public, secret = generate_keys(name, directory, force=force)
    except SecurityConfigError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"public key: {public}\nsecret key: {secret} (keep it on this host)")
