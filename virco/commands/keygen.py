"""Make an Ed25519 key pair for signing builds: `virco keygen --out KEY`.

Writes the private key to KEY (PEM, PKCS #8, mode 0600: readable by you alone) and the public
key to KEY.pub (PEM), and prints the key's fingerprint. `virco build --sign KEY` signs a build's
manifest with the private key; `virco verify --trust KEY.pub` accepts only builds it signed.
Keep KEY on the build machine, give the factory KEY.pub.

An existing KEY or KEY.pub is never replaced, not even one virco wrote (a key cannot be made
again, and builds signed with it would no longer verify): give another name.
"""

from __future__ import annotations

import argparse
import contextlib
import os

from ..outputs import OutputError, check_file, claim_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="KEY",
                        help="the private key's file (mode 0600); the public key goes to "
                             "KEY.pub")


def run(args: argparse.Namespace) -> int:
    from ..signing import generate_key_pair

    public = f"{args.out}.pub"
    for option, path in (("--out", args.out), ("--out", public)):
        if os.path.lexists(path):
            raise OutputError(f"{option} {path}: exists; virco keygen never replaces a key (it "
                              f"cannot be made again): give another name")
        check_file(path, option)  # the path rules (its folder exists, no link, ...)
    with contextlib.ExitStack() as stack:
        claims = [stack.enter_context(claim_file(p, "--out")) for p in (args.out, public)]
        for claim in claims:  # under the lock: still nothing there
            if os.path.lexists(claim.path):
                raise OutputError(f"--out {claim.text}: exists; virco keygen never replaces a "
                                  f"key: give another name")
        private_pem, public_pem, fp = generate_key_pair()
        claims[0].write(private_pem, mode=0o600)
        claims[1].write(public_pem, mode=0o644)
    print(f"wrote {args.out} (private key, mode 0600: keep it on the build machine) and "
          f"{public} (public key, for virco verify --trust); Ed25519 key {fp}")
    return 0
