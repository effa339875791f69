"""Credentials out of what is shown or stored: service addresses (Ray, MLflow) may carry a
user and password or a token, and must not reach logs, MLflow params, the run folder or an
error message with them. Standard library only, so every layer may use it."""

from __future__ import annotations

import re


#: ``user:password@`` / ``token@`` before a host, with or without a scheme (``user:pw@host:6379``)
_USERINFO = re.compile(r"(?P<start>[A-Za-z][\w+.\-]*://|(?<![\w.\-~%!$&'()*+,;=:/@]))"
                       r"(?P<user>[^\s/?#@:'\"<>]*)(?P<pw>:[^\s/?#@'\"<>]*)?@(?=[\w\[])")
#: query or fragment parameters whose value is a credential (``?token=``, ``&password=``, ``sig=``...)
SECRET_PARAMS = ("token", "password", "passwd", "pwd", "secret", "signature", "sig", "key", "credential", "auth")
_SECRET_PARAM = re.compile(r"(?P<sep>[?&;#])(?P<name>[^=&;#\s'\"]*(?:" + "|".join(SECRET_PARAMS) + r")[^=&;#\s'\"]*)"
                           r"=(?P<value>[^&;#\s'\"<>]*)", re.IGNORECASE)


def redact(text: str) -> str:
    """``text`` (a URI, or a message holding URIs) with every credential replaced by ``***``:
    a password (``user:***@host``), a user part without one, which is then the credential
    (``https://***@host``), and the value of a query parameter named like a credential
    (``?token=***``, ``password``, ``key``, ``secret``, ``signature``...). For logs, params,
    the run folder's config.yaml, messages and returned values; idempotent."""
    def userinfo(m: re.Match) -> str:
        if not m["user"] and not m["pw"]:
            return m[0]
        return f"{m['start']}{m['user']}:***@" if m["pw"] is not None else f"{m['start']}***@"

    return _SECRET_PARAM.sub(r"\g<sep>\g<name>=***", _USERINFO.sub(userinfo, text))
