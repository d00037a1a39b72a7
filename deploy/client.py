"""Client commands: ``groundling query | interpret | say | feedback | status``.

Each is a short-lived Zenoh client session (default ``tcp/127.0.0.1:7447``). Against a secured
router, name yourself with ``--user client`` (the password is read from ``--passwords``, Zenoh's
``usrpwd`` dictionary file) or hand over a complete ``--zenoh-config`` (TLS, credentials).
With ``--json`` the answer is one JSON document on standard output and nothing else.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import threading
import time
from urllib.parse import quote

import zenoh

from common.keys import Keys
from common.messages import Feedback, Interpretation, Mappings, Utterance, encode
from common.runtime import add_connection_arguments, session_config
from common.wire import MSGPACK, ContractError, unpackb
from deploy.deployment import ETC
from deploy.router import router_token
from deploy.security import read_passwords


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    add_connection_arguments(parser)
    parser.add_argument("--user", default=None, help="Zenoh user name towards a secured router")
    parser.add_argument("--passwords", default=f"{ETC}/passwords.txt", metavar="FILE",
                        help="usrpwd dictionary to read --user's password from")
    parser.add_argument("--timeout", type=float, default=5.0, metavar="S", help="seconds to wait for answers")
    if name == "query":
        g = parser.add_mutually_exclusive_group()
        g.add_argument("--word", default=None, help="only this word's mapping")
        g.add_argument("--percept", default=None, help="only this percept's mapping, e.g. color:1")
    if name == "interpret":
        parser.add_argument("text", help="the instruction to ground, e.g. \"lift up the red bottle\"")
        parser.add_argument("--situation", default=None, metavar="ID",
                            help="also resolve it against this situation's scene: which object it means and "
                                 "which action it asks for (latest: the newest scene clustered)")
    if name == "say":
        parser.add_argument("text", help="the instruction as spoken")
        parser.add_argument("--situation", required=True, help="the situation it belongs to")
        parser.add_argument("--tokens", nargs="+", default=None, help="units already segmented (optional)")
    if name == "feedback":
        parser.add_argument("word", help="a word or phrase of the situation's utterance")
        g = parser.add_mutually_exclusive_group(required=True)
        g.add_argument("--object", type=int, default=None, metavar="N",
                       help="the object (its index in the situation's scene) the word does or does not refer to")
        g.add_argument("--percept", default=None, metavar="P", help="the percept, e.g. shape:3")
        parser.add_argument("--situation", required=True, help="the situation the feedback is about")
        v = parser.add_mutually_exclusive_group(required=True)
        v.add_argument("--correct", action="store_true", help="the word refers to it")
        v.add_argument("--wrong", action="store_true", help="the word does not refer to it")
    if name in ("say", "feedback"):
        parser.add_argument("--no-confirm", action="store_true",
                            help="put once without checking, through a second session, that the router "
                                 "passed the message on")
    else:
        parser.add_argument("--json", action="store_true", help="one JSON document on standard output")


def _config(args: argparse.Namespace) -> zenoh.Config:
    conf = session_config(args)
    if args.user:
        try:
            password = read_passwords(args.passwords)[args.user]
        except (FileNotFoundError, KeyError):
            raise ValueError(f"no password for {args.user!r} in {args.passwords}") from None
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(args.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return conf


def _endpoints(conf: zenoh.Config) -> list[str]:
    try:
        return list(json.loads(conf.get_json("connect/endpoints")) or [])
    except Exception:  # an unusual configuration: no endpoint to probe
        return []


def _listening(endpoint: str, timeout: float = 1.0) -> bool:
    """Whether something accepts TCP connections at a ``tcp/`` or ``tls/`` ``host:port`` endpoint."""
    proto, _, addr = endpoint.partition("/")
    if proto not in ("tcp", "tls") or ":" not in addr:
        return False
    host, _, port = addr.split("#", 1)[0].rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def connect_failure(conf: zenoh.Config, exc: Exception) -> str:
    """Why a session could not open, in words a user can act on: no router at the endpoints, or a
    router that is there and refused us (credentials, TLS certificates)."""
    endpoints = _endpoints(conf)
    up = [e for e in endpoints if _listening(e)]
    if up:
        return (f"refused by the router at {', '.join(up)} (credentials? check --user and --passwords, "
                f"or the TLS settings of --zenoh-config): {exc}")
    where = ", ".join(endpoints) if endpoints else "the configured endpoints"
    return f"no router at {where} (is it running? `groundling up` starts one): {exc}"


def wait_for_receiver(publisher: zenoh.Publisher, timeout: float) -> bool:
    """Whether some subscriber matches ``publisher`` within ``timeout`` seconds (Zenoh's matching status)."""
    deadline = time.monotonic() + timeout
    while not publisher.matching_status.matching:
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)
    return True


def put_confirmed(session: zenoh.Session, conf: zenoh.Config, key: str, payload: bytes, timeout: float) -> bool:
    """Put ``payload`` on ``key`` until a second session of the same user sees it pass the router.

    A router's access control drops a put it does not allow without telling the publisher, and
    Zenoh's matching status still shows the subscribers behind it. The router never sends a sample
    back on the link it came in by, so a second session (a second link) subscribes and the put is
    repeated until that session receives it: a repeat is harmless by the contract, and the
    subscriber's declaration may reach the router after the first put. False after ``timeout``
    seconds without seeing it (the router refused the put, or this user may not subscribe to the
    key either).
    """
    seen = threading.Event()
    with zenoh.open(conf) as probe:
        sub = probe.declare_subscriber(key, lambda s: seen.set() if s.payload.to_bytes() == payload else None)
        try:
            deadline = time.monotonic() + timeout
            while True:
                session.put(key, payload, encoding=zenoh.Encoding(MSGPACK))
                if seen.wait(min(0.25, max(0.0, deadline - time.monotonic()))):
                    return True
                if time.monotonic() >= deadline:
                    return False
        finally:
            sub.undeclare()


def get_one(session: zenoh.Session, selector: str, timeout: float) -> dict:
    """The first answer to ``selector`` as a map; raises LookupError on silence or an error reply."""
    # One service answers each key: unconsolidated, the first reply arrives without waiting for
    # the query's final message.
    for reply in session.get(selector, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is not None:
            return unpackb(reply.ok.payload.to_bytes())
        payload = reply.err.payload.to_bytes()
        try:
            err = json.loads(payload)
        except ValueError:
            try:
                err = unpackb(payload)
            except ContractError:
                err = {"error": payload.decode(errors="replace")}
        raise LookupError(err.get("error", str(err)) if isinstance(err, dict) else str(err))
    raise LookupError(f"no answer to {selector} within {timeout:.0f} s (is grounding running, and may you query it?)")


def alive_services(session: zenoh.Session, keys: Keys, timeout: float = 2.0) -> list[str]:
    """Names of the services (and routers, as ``router/<name>``) whose liveliness token is seen."""
    prefix = keys.key("services/")
    names = set()
    for sel in {keys.key("services/**"), router_token("*")}:
        for r in session.liveliness().get(sel, timeout=timeout):
            if r.ok is not None:
                k = str(r.ok.key_expr)
                names.add(k[len(prefix):] if k.startswith(prefix) else k[len("services/"):])
    return sorted(names)


def _print_mappings(m: Mappings) -> None:
    print(f"{m.situations} situations grounded")
    if m.words:
        width = max(len(w) for w in m.words)
        for w, e in sorted(m.words.items(), key=lambda kv: kv[1]["percept"]):
            print(f"  {w:<{width}}  ->  {e['percept']:<10} count {e['count']:>4}  confidence {e['confidence']:.2f}")
    elif m.percepts:
        for p, e in sorted(m.percepts.items()):
            print(f"  {p:<10}  <-  {e['word']}  count {e['count']}  confidence {e['confidence']:.2f}")
    else:
        print("  (no mapping)")
    if m.auxiliary:
        print("auxiliary: " + ", ".join(sorted(m.auxiliary)))
    if m.phrases:
        print("phrases: " + ", ".join(sorted(m.phrases)))


def _put(name: str, session: zenoh.Session, conf: zenoh.Config, args: argparse.Namespace, key: str,
         payload: bytes, what: str) -> bool:
    """Publish ``payload`` on ``key`` once a grounding service subscribes, confirmed through a
    second session unless ``--no-confirm``; False, with the reason on standard error, when not."""
    pub = session.declare_publisher(key, encoding=zenoh.Encoding(MSGPACK))
    try:
        if not wait_for_receiver(pub, min(args.timeout, 3.0)):
            print(f"groundling {name}: nothing receives {key}: no grounding service subscribes "
                  f"to it (is it running, under this --namespace?); not published", file=sys.stderr)
            return False
    finally:
        pub.undeclare()
    if args.no_confirm:
        session.put(key, payload, encoding=zenoh.Encoding(MSGPACK))
    elif not put_confirmed(session, conf, key, payload, min(args.timeout, 3.0)):
        print(f"groundling {name}: the router did not pass the {what} on {key}: its access "
              f"control does not let {args.user or 'this user'} publish there (behind a secured "
              f"router only the user robot may), or does not let it subscribe there to check "
              f"(--no-confirm skips the check)", file=sys.stderr)
        return False
    return True


def run(name: str, args: argparse.Namespace) -> int:
    try:
        keys = Keys(args.namespace)
        conf = _config(args)
    except ValueError as exc:
        print(f"groundling {name}: {exc}", file=sys.stderr)
        return 2
    try:
        session = zenoh.open(conf)
    except Exception as exc:
        print(f"groundling {name}: cannot connect: {connect_failure(conf, exc)}", file=sys.stderr)
        return 1
    with session:
        try:
            if name == "status":
                names = alive_services(session, keys, args.timeout)
                if args.json:
                    print(json.dumps({"alive": names}))
                else:
                    print("\n".join(names) if names else "no service alive")
                return 0 if names else 1
            if name == "query":
                params = [f"word={quote(args.word, safe='')}"] if args.word else []
                params += [f"percept={quote(args.percept, safe='')}"] if args.percept else []
                sel = keys.mappings + ("?" + ";".join(params) if params else "")
                d = get_one(session, sel, args.timeout)
                m = Mappings.from_wire(d)
                if args.json:
                    print(json.dumps(m.to_wire()))
                else:
                    _print_mappings(m)
                return 0
            if name == "interpret":
                sel = f"{keys.interpret}?text={quote(args.text, safe='')}"
                if args.situation is not None:
                    sel += f";situation={quote(args.situation, safe='')}"
                d = get_one(session, sel, args.timeout)
                it = Interpretation.from_wire(d)
                if args.json:
                    print(json.dumps(it.to_wire()))
                else:
                    for g in it.grounded:
                        what = "auxiliary" if g.get("auxiliary") else (g.get("percept") or "?")
                        print(f"  {g['token']:<16} {what:<10} {float(g.get('confidence') or 0):.2f}")
                    if it.referent is not None:
                        r = it.referent
                        scores = ", ".join(f"{c['object']}: {c['score']:.2f}" for c in r.get("candidates", []))
                        print(f"referent: object {r['object'] if r['object'] is not None else 'none'} "
                              f"(confidence {r['confidence']:.2f}; scores {scores or 'no objects'})")
                    if it.action is not None:
                        print(f"action: {it.action['percept'] or 'none'} (confidence {it.action['confidence']:.2f})")
                return 0
            if name == "say":
                msg = Utterance(situation=args.situation, text=args.text, tokens=args.tokens)
                Utterance.from_wire(msg.to_wire())  # refuse what the services would refuse
                if not _put(name, session, conf, args, keys.utterance, encode(msg), "utterance"):
                    return 1
                print(f"published on {keys.utterance}: {args.text!r} ({args.situation})", file=sys.stderr)
                return 0
            if name == "feedback":
                msg = Feedback(situation=args.situation, word=args.word, correct=bool(args.correct),
                               object=args.object, percept=args.percept)
                Feedback.from_wire(msg.to_wire())
                if not _put(name, session, conf, args, keys.feedback, encode(msg), "feedback"):
                    return 1
                what = f"object {args.object}" if args.object is not None else args.percept
                print(f"published on {keys.feedback}: {args.word!r} {'is' if args.correct else 'is not'} {what} "
                      f"({args.situation})", file=sys.stderr)
                return 0
        except (LookupError, ContractError) as exc:
            print(f"groundling {name}: {exc}", file=sys.stderr)
            return 1
    raise ValueError(f"unknown client command {name!r}")
