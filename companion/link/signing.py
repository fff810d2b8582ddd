"""MAVLink 2 message signing: the one place for it, for the daemon and the emulator.

- **Key file** (:func:`load_key`, :func:`write_key`): 32 secret bytes stored as 64 hex
  digits and a newline, mode 0600. A file readable or writable by group / others, a
  missing file, or anything but 64 hex digits is refused with a
  :class:`~companion.configtools.ConfigError` naming the file, the config key and why.
- **Signing** (:class:`LinkSigning`): pymavlink's ``setup_signing`` signs what we send
  (link id, timestamp in 10 us units since 2015-01-01 UTC from the wall clock); incoming
  signatures are checked here as the MAVLink spec and its C library do it (signature
  first, then the per-stream ``(link id, system, component)`` timestamp, which must
  grow; a new stream may be at most 60 s behind our timestamp). pymavlink's own check
  records a stream's timestamp *before* verifying the signature, so one forged packet
  with a far-future timestamp would lock the real sender out; ours does not.
- **Accept callback**: unsigned packets are rejected except the message ids in
  ``allow_unsigned_ids`` (default RADIO_STATUS, which SiK radios send unsigned, as the
  spec suggests); badly signed packets are always rejected. Every decision is counted
  (:class:`SigningCounts`).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import hmac
import os
import stat
import struct
import tempfile
import time
from dataclasses import asdict, dataclass
from typing import Any

from companion.configtools import ConfigError

KEY_LEN_BYTES = 32
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z
TICKS_PER_S = 100_000  # the signing timestamp counts 10 us
NEW_STREAM_MAX_AGE_TICKS = 60 * TICKS_PER_S  # spec: a new stream may lag us by 1 minute
MSG_ID_RADIO_STATUS = 109
DEFAULT_ALLOW_UNSIGNED_IDS = frozenset({MSG_ID_RADIO_STATUS})
SIGNATURE_REJECTED = "invalid signature"  # pymavlink's BAD_DATA reason (lower case)


def signing_timestamp_now(unix_s: float | None = None) -> int:
    """The MAVLink 2 signing timestamp of the wall clock: 10 us ticks since 2015-01-01."""
    t_s = time.time() if unix_s is None else unix_s
    return max(0, int((t_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S))


def key_fingerprint(key: bytes) -> str:
    """8 hex digits of SHA-256(key): compare keys on two machines without showing them."""
    return hashlib.sha256(key).hexdigest()[:8]


def parse_key(data: bytes, src: str, key: str = "") -> bytes:
    """64 hex digits, optionally followed by one newline (``\\n`` or ``\\r\\n``)."""
    text = data[:-2] if data.endswith(b"\r\n") else data[:-1] if data.endswith(b"\n") else data
    want = f"{2 * KEY_LEN_BYTES} hex digits (a {KEY_LEN_BYTES}-byte key, as `companion " \
           "keygen` writes)"
    if len(text) != 2 * KEY_LEN_BYTES:
        raise ConfigError(src, key, f"signing key file holds {len(data)} bytes; expected {want}")
    try:
        raw = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        raise ConfigError(src, key, f"signing key file is not {want}") from None
    if raw == bytes(KEY_LEN_BYTES):
        raise ConfigError(src, key, "signing key is all zeros (that means 'signing off' in "
                          "SETUP_SIGNING); run `companion keygen`")
    return raw


def load_key(path: str, key: str = "") -> bytes:
    """Read and validate a key file (see the module doc); ``key`` is the config key or
    option that named it, for the error message."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        raise ConfigError(path, key, "signing key file not found (create one with "
                          "`companion keygen FILE`)") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ConfigError(path, key, "signing key file is a symbolic link; name the "
                              "file itself") from None
        raise ConfigError(path, key, f"cannot open signing key file: {exc.strerror}") from None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(path, key, "signing key file is not a regular file")
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise ConfigError(path, key, f"signing key file has mode {mode:04o}: readable or "
                              f"writable by group/others; refused (chmod 600 {path})")
        data = fh.read(4096)
    return parse_key(data, path, key)


def write_key(path: str, force: bool = False) -> bytes:
    """Create a key file: ``os.urandom(32)`` as 64 hex digits + newline, mode 0600.
    Refuses an existing file unless ``force`` (then replaced atomically, still 0600)."""
    key = os.urandom(KEY_LEN_BYTES)
    body = (key.hex() + "\n").encode("ascii")
    if not force:
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            raise ConfigError(path, "", "exists; refusing to overwrite a signing key "
                              "(use --force to replace it)") from None
        except OSError as exc:
            raise ConfigError(path, "", f"cannot create: {exc.strerror}") from None
        try:
            _write_all(fd, body)
        except OSError as exc:
            with contextlib.suppress(OSError):
                os.unlink(path)
            raise ConfigError(path, "", f"cannot write: {exc.strerror}") from None
        return key
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=".keygen-", dir=folder)  # mode 0600, O_EXCL
    except OSError as exc:
        raise ConfigError(path, "", f"cannot create: {exc.strerror}") from None
    try:
        _write_all(fd, body)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise ConfigError(path, "", f"cannot write: {exc.strerror}") from None
    return key


def _write_all(fd: int, body: bytes) -> None:
    try:
        os.fchmod(fd, 0o600)  # exactly 0600, whatever the umask
        view = memoryview(body)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


@dataclass(frozen=True)
class SigningCounts:
    """What one link's signing decided so far."""

    accepted_signed: int = 0
    accepted_unsigned_allowed: int = 0  # allow-listed ids (RADIO_STATUS) sent unsigned
    rejected_unsigned: int = 0  # unsigned (or MAVLink 1) packets
    rejected_bad_signature: int = 0  # wrong key or altered packet
    rejected_replay: int = 0  # timestamp not newer than its stream's, or a new stream > 60 s old
    timestamp: int = 0  # our current signing timestamp (10 us since 2015-01-01)

    @property
    def rejected(self) -> int:
        return self.rejected_unsigned + self.rejected_bad_signature + self.rejected_replay

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class LinkSigning:
    """Signing on one pymavlink connection (``mavutil.mavlink_connection``): set up with
    its ``setup_signing``, our signature check and accept callback installed."""

    def __init__(self, conn: Any, key: bytes, link_id: int, *,
                 allow_unsigned_ids: frozenset[int] = DEFAULT_ALLOW_UNSIGNED_IDS,
                 initial_timestamp: int | None = None) -> None:
        if len(key) != KEY_LEN_BYTES:
            raise ValueError(f"signing key must be {KEY_LEN_BYTES} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"signing link id must be 0..255, got {link_id}")
        self.conn = conn
        self.mav = conn.mav
        self.link_id = link_id
        self.fingerprint = key_fingerprint(key)
        self.allow_unsigned_ids = allow_unsigned_ids
        self._accepted_signed = 0
        self._accepted_allowed = 0
        self._rejected_unsigned = 0
        self._rejected_bad = 0
        self._rejected_replay = 0
        self._last_was_signed = False
        conn.setup_signing(bytes(key), sign_outgoing=True,
                           allow_unsigned_callback=self._accept_unsigned,
                           initial_timestamp=initial_timestamp if initial_timestamp is not None
                           else signing_timestamp_now(), link_id=link_id)
        self.mav.check_signature = self._check_signature  # shadows MAVLink.check_signature

    # --- pymavlink hooks ---------------------------------------------------------
    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int
                         ) -> bool:
        """Signature, then the stream's timestamp (as mavlink_signature_check in C)."""
        s = self.mav.signing
        h = hashlib.sha256()
        h.update(s.secret_key)
        h.update(bytes(msgbuf[:-6]))
        if not hmac.compare_digest(h.digest()[:6], bytes(msgbuf[-6:])):
            self._rejected_bad += 1
            self._last_was_signed = True
            return False
        link_id = msgbuf[-13]
        t_low, t_high = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        ts = t_low | (t_high << 32)
        stream = (link_id, src_system, src_component)
        last = s.stream_timestamps.get(stream)
        if (last is not None and ts <= last) or (
                last is None and ts + NEW_STREAM_MAX_AGE_TICKS < s.timestamp):
            self._rejected_replay += 1
            self._last_was_signed = True
            return False
        s.stream_timestamps[stream] = ts
        s.timestamp = max(s.timestamp, ts)
        self._accepted_signed += 1
        return True

    def _accept_unsigned(self, _mav: Any, msg_id: int) -> bool:
        """pymavlink calls this for every packet that is unsigned or failed the check."""
        if self._last_was_signed:  # badly signed / replayed: counted, never accepted
            self._last_was_signed = False
            return False
        if msg_id in self.allow_unsigned_ids:
            self._accepted_allowed += 1
            return True
        self._rejected_unsigned += 1
        return False

    # --- upkeep and counters -----------------------------------------------------
    def refresh_timestamp(self, unix_s: float | None = None) -> int:
        """Keep our timestamp at least the wall clock's (pymavlink only adds 1 per packet,
        so a long run would fall behind and a restarted peer would see a stale stream)."""
        s = self.mav.signing
        s.timestamp = max(int(s.timestamp), signing_timestamp_now(unix_s))
        return int(s.timestamp)

    def counts(self) -> SigningCounts:
        return SigningCounts(self._accepted_signed, self._accepted_allowed,
                             self._rejected_unsigned, self._rejected_bad,
                             self._rejected_replay, int(self.mav.signing.timestamp))

    def describe(self) -> str:
        return f"signing on: link id {self.link_id}, key fingerprint {self.fingerprint}"

    def summary(self) -> str:
        c = self.counts()
        return (f"signing: {c.accepted_signed} signed packets accepted, "
                f"{c.accepted_unsigned_allowed} unsigned allow-listed; rejected "
                f"{c.rejected_unsigned} unsigned, {c.rejected_bad_signature} bad signature, "
                f"{c.rejected_replay} replayed/stale")


def is_signature_rejection(msg: Any) -> bool:
    """A pymavlink BAD_DATA produced by a signature rejection (already counted here)."""
    return msg.get_type() == "BAD_DATA" and \
        str(getattr(msg, "reason", "")).lower().startswith(SIGNATURE_REJECTED)


__all__ = ["DEFAULT_ALLOW_UNSIGNED_IDS", "KEY_LEN_BYTES", "LinkSigning", "SigningCounts",
           "is_signature_rejection", "key_fingerprint", "load_key", "parse_key",
           "signing_timestamp_now", "write_key"]
