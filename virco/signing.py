"""Ed25519 signatures of a build's manifest: ``virco keygen``, ``build --sign``, ``verify --trust``.

A build's ``manifest.json`` holds the SHA-256 of every file of the build, so a signature of the
manifest's bytes vouches for all of them. The signature goes beside it, in :data:`SIGNATURE`
(JSON: the algorithm, the signer's public key and the signature, base64), which the manifest
does not list (it cannot hold its own signature) and the folder's record does.

Keys are PEM files: the private key PKCS #8 (unencrypted, written with mode 0600 and refused
for signing when others may read it), the public key SubjectPublicKeyInfo. A key is named by its
fingerprint, ``SHA256:`` and the base64 of the SHA-256 of its 32 raw bytes (as OpenSSH does).

Ed25519 (``cryptography``) signatures are deterministic: two builds of the same inputs signed
with the same key are byte-identical.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import stat
from pathlib import Path

__all__ = ["SIGNATURE", "ALGORITHM", "KeyFileError", "SignatureInfo", "generate_key_pair",
           "load_private_key", "load_public_key", "fingerprint", "sign", "signature_text",
           "read_signature", "check_signature"]

#: The signature of ``manifest.json``, beside it in the build folder.
SIGNATURE = "manifest.json.sig"
ALGORITHM = "Ed25519"
_MAX_KEY_BYTES = 64 << 10


class KeyFileError(ValueError):
    """A key file that cannot be used: the message names the file and the rule."""


def _raw_public(public_key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def fingerprint(public_key) -> str:
    """``SHA256:`` + base64 (unpadded) of the SHA-256 of the raw 32-byte public key."""
    digest = hashlib.sha256(_raw_public(public_key)).digest()
    return "SHA256:" + base64.b64encode(digest).decode("ascii").rstrip("=")


def generate_key_pair() -> tuple[bytes, bytes, str]:
    """A new key pair: (private key PEM, public key PEM, fingerprint)."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    key = Ed25519PrivateKey.generate()
    private = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
    public = key.public_key().public_bytes(serialization.Encoding.PEM,
                                           serialization.PublicFormat.SubjectPublicKeyInfo)
    return private, public, fingerprint(key.public_key())


def _read_key_file(path: str | os.PathLike, option: str) -> tuple[bytes, os.stat_result]:
    text = os.fspath(path)
    try:
        fd = os.open(text, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK)
    except OSError as exc:
        if os.path.islink(text):
            raise KeyFileError(f"{option} {text}: is a symbolic link; give the key file itself"
                            ) from None
        raise KeyFileError(f"{option} {text}: cannot read the key: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise KeyFileError(f"{option} {text}: not a key file (not a regular file)")
        if st.st_size > _MAX_KEY_BYTES:
            raise KeyFileError(f"{option} {text}: not a key file ({st.st_size} bytes)")
        with os.fdopen(os.dup(fd), "rb") as f:
            data = f.read(_MAX_KEY_BYTES + 1)
    finally:
        os.close(fd)
    return data, st


def load_private_key(path: str | os.PathLike, option: str = "--sign"):
    """The Ed25519 private key of a PEM file that only its owner can read.

    Raises
    ------
    KeyFileError
        The file is missing, a link, readable by others, or not an Ed25519 private key in PEM.
    """
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    text = os.fspath(path)
    data, st = _read_key_file(path, option)
    if st.st_mode & 0o077:
        raise KeyFileError(f"{option} {text}: the private key may be read by others (mode "
                        f"{stat.S_IMODE(st.st_mode):04o}); chmod 600 {text}, or make a new key "
                        f"with virco keygen")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as exc:
        why = "it is encrypted" if "encrypted" in str(exc).lower() or isinstance(
            exc, TypeError) else "not a PEM private key"
        raise KeyFileError(f"{option} {text}: not a key virco can sign with ({why}; virco keygen "
                        f"makes one)") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFileError(f"{option} {text}: not an Ed25519 private key (virco keygen makes one)")
    return key


def load_public_key(path: str | os.PathLike, option: str = "--trust"):
    """The Ed25519 public key of a PEM file (``KEY.pub`` of :func:`generate_key_pair`)."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    text = os.fspath(path)
    data, _ = _read_key_file(path, option)
    if b"PRIVATE KEY" in data:
        raise KeyFileError(f"{option} {text}: is a private key; give the public key (KEY.pub), "
                        f"and keep the private one off the factory's machines")
    try:
        key = serialization.load_pem_public_key(data)
    except (ValueError, TypeError):
        raise KeyFileError(f"{option} {text}: not a PEM public key (virco keygen writes one, "
                        f"KEY.pub)") from None
    if not isinstance(key, Ed25519PublicKey):
        raise KeyFileError(f"{option} {text}: not an Ed25519 public key")
    return key


def sign(private_key, manifest: bytes) -> dict:
    """The signature document of ``manifest`` (the bytes of ``manifest.json``)."""
    public = private_key.public_key()
    return {"algorithm": ALGORITHM, "signed": "manifest.json",
            "public_key": base64.b64encode(_raw_public(public)).decode("ascii"),
            "fingerprint": fingerprint(public),
            "signature": base64.b64encode(private_key.sign(manifest)).decode("ascii")}


def signature_text(doc: dict) -> str:
    return json.dumps(doc, indent=1, sort_keys=True) + "\n"


class SignatureInfo:
    """A build's signature file, read: ``fingerprint`` of the key it names, and its bytes."""

    def __init__(self, public_raw: bytes, signature: bytes):
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

        self.public_key = Ed25519PublicKey.from_public_bytes(public_raw)
        self.signature = signature
        self.fingerprint = fingerprint(self.public_key)


def read_signature(path: Path) -> SignatureInfo:
    """The signature file of a build.

    Raises
    ------
    ValueError
        It is not a signature file virco wrote (the message says why, without its bytes).
    """
    try:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > _MAX_KEY_BYTES:
            raise ValueError("not a regular file of a signature's size")
        doc = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"unreadable ({exc.__class__.__name__})") from None
    if not isinstance(doc, dict) or doc.get("algorithm") != ALGORITHM \
            or doc.get("signed") != "manifest.json":
        raise ValueError(f"not an {ALGORITHM} signature of manifest.json")
    try:
        raw = base64.b64decode(doc.get("public_key", ""), validate=True)
        sig = base64.b64decode(doc.get("signature", ""), validate=True)
        if len(raw) != 32 or len(sig) != 64:
            raise ValueError
        return SignatureInfo(raw, sig)
    except (ValueError, TypeError):
        raise ValueError("its key or signature is not base64 of an Ed25519 key and "
                         "signature") from None


def check_signature(info: SignatureInfo, trusted, manifest: bytes) -> str | None:
    """None if ``info`` is a signature of ``manifest`` by the ``trusted`` public key, else why
    not (one phrase)."""
    from cryptography.exceptions import InvalidSignature

    if _raw_public(info.public_key) != _raw_public(trusted):
        return (f"signed by key {info.fingerprint}, not by the trusted key "
                f"{fingerprint(trusted)}")
    try:
        trusted.verify(info.signature, manifest)
    except InvalidSignature:
        return f"the signature does not match manifest.json (key {fingerprint(trusted)})"
    return None
