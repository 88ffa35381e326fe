"""The web token: how one is made, when one is good enough, and how a config file gets one.

Standard library only, so ``scripts/install.sh`` can run this file with the system's ``python3``
before any venv exists (``python3 src/mikes/webtoken.py ensure /etc/mikes/mikes.yaml``); the
daemon's config check (:class:`mikes.params.WebParams`) and ``mikes config token`` use the same
functions. No function here puts a token into an error message.
"""

from __future__ import annotations

import ipaddress
import re
import secrets
import sys

#: The shipped token. Good enough on the loopback interface only.
DEFAULT_TOKEN = "change-me"
#: Off the loopback interface a token must be at least this long.
MIN_TOKEN_CHARS = 16
#: Random bytes of a new token (32 URL-safe characters).
TOKEN_BYTES = 24

_WEB_SECTION = re.compile(r"^web:[ \t]*(#.*)?$")
_TOKEN_LINE = re.compile(r"^(?P<indent>[ \t]+)token:[ \t]*(?P<value>.*?)[ \t]*$")


def new_token() -> str:
    """A fresh random token (``secrets.token_urlsafe``: 32 characters of ``A-Za-z0-9_-``)."""
    return secrets.token_urlsafe(TOKEN_BYTES)


def is_loopback(host: str) -> bool:
    """True for an address only this machine reaches (127.0.0.0/8, ::1, ``localhost``)."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip().strip("[]")).is_loopback
    except ValueError:
        return False  # a host name (or 0.0.0.0, '') serves more than this machine


def serving_problem(host: str, token: str) -> str | None:
    """Why serving ``host`` with ``token`` would let strangers in (None: it would not).

    On the loopback interface any non-empty token will do; anywhere else the token must not be
    the shipped default and must have at least MIN_TOKEN_CHARS characters.
    """
    if is_loopback(host):
        return None
    fix = "make one with `mikes config token`"
    if token == DEFAULT_TOKEN:
        return (f"web.token is the shipped default, which anyone may read; refusing to serve "
                f"{host} with it ({fix})")
    if len(token.strip()) < MIN_TOKEN_CHARS:
        return (f"web.token has {len(token.strip())} characters, fewer than the "
                f"{MIN_TOKEN_CHARS} needed to serve {host} ({fix})")
    return None


# -- the token in a config file's text (no YAML library: install.sh runs this before the venv) --
def _web_block(lines: list[str]) -> tuple[int, int] | None:
    """Line range (start of ``web:``, end of its block) of the top-level ``web`` section."""
    for i, line in enumerate(lines):
        if _WEB_SECTION.match(line):
            end = i + 1
            while end < len(lines) and (not lines[end].strip() or lines[end][0] in " \t#"):
                end += 1
            return i, end
    return None


def _unquote(value: str) -> str:
    quoted = re.match(r"""^(['"])(.*?)\1""", value)
    if quoted:
        return quoted.group(2)
    return re.sub(r"[ \t]+#.*$", "", value)


def config_token(text: str) -> str | None:
    """The ``web.token`` a config file's text sets (None: it sets none, the default applies)."""
    lines = text.splitlines()
    block = _web_block(lines)
    if block is None:
        return None
    for line in lines[block[0] + 1:block[1]]:
        m = _TOKEN_LINE.match(line)
        if m:
            return _unquote(m.group("value"))
    return None


def with_token(text: str, token: str) -> str:
    """``text`` with ``web.token`` set to ``token`` (the line replaced, or added), quoted so
    YAML reads it as a string whatever its characters."""
    lines = text.splitlines()
    block = _web_block(lines)
    if block is None:
        return text.rstrip("\n") + f"\n\nweb:\n  token: '{token}'\n"
    start, end = block
    for i in range(start + 1, end):
        m = _TOKEN_LINE.match(lines[i])
        if m:
            lines[i] = f"{m.group('indent')}token: '{token}'"
            return "\n".join(lines) + "\n"
    indent = next((re.match(r"[ \t]+", x).group(0) for x in lines[start + 1:end]
                   if x.strip() and not x.lstrip().startswith("#")), "  ")
    lines.insert(start + 1, f"{indent}token: '{token}'")
    return "\n".join(lines) + "\n"


def needs_token(token: str | None) -> bool:
    """True when a config sets no token of its own (none, empty or the shipped default)."""
    return token is None or not token.strip() or token == DEFAULT_TOKEN


def ensure_token(path: str) -> bool:
    """Give the config file at ``path`` a fresh token unless it has its own; True if written.

    An existing token other than the shipped default is never replaced.
    """
    with open(path, encoding="utf-8") as f:
        text = f.read()
    if not needs_token(config_token(text)):
        return False
    token = new_token()
    updated = with_token(text, token)
    if config_token(updated) != token:  # a layout this editor does not understand
        raise ValueError(f"{path}: cannot find where to put web.token; set it by hand")
    with open(path, "w", encoding="utf-8") as f:
        f.write(updated)
    return True


def main(argv: list[str]) -> int:
    """``webtoken.py ensure PATH``: give the config file PATH a token unless it has its own;
    prints ``generated`` or ``kept`` (never the token)."""
    if len(argv) == 2 and argv[0] == "ensure":
        try:
            written = ensure_token(argv[1])
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            print(f"webtoken: {exc}", file=sys.stderr)
            return 2
        print("generated" if written else "kept")
        return 0
    print("usage: webtoken.py ensure CONFIG", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
