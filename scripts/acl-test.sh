#!/usr/bin/env bash
# Access control, tested: `warl router` configured from deploy/zenoh/router-acl.json5
# (user/password authentication + access_control), with a credentials file generated here,
# and clients logging in as learner / actor / dashboard (eclipse-zenoh, Python):
#   - actor publishing on warl/<run>/policy      -> refused (no subscriber receives it)
#   - dashboard publishing on warl/<run>/policy  -> refused
#   - learner publishing on warl/<run>/policy    -> received
#   - actor publishing on warl/<run>/rollouts/a1 -> received
#   - learner publishing on warl/<run>/rollouts/a1 -> refused
#   - a wrong password                           -> the session cannot open
# Exit 0 when all hold.
#
# The router is warl's own (`warl router --zenoh-config`, the file's access control and
# authentication as deployed; only the credentials path and the listen port are this test's).
#   scripts/acl-test.sh                          # builds target/release/warl if needed
#   WARL_BIN=/path/to/warl scripts/acl-test.sh
#   PYTHON=/path/to/python scripts/acl-test.sh   # an interpreter that has zenoh 1.10
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
t0=$(date +%s)

zenoh_ok() { "$1" -c 'import zenoh, importlib.metadata as m, sys; sys.exit(0 if m.version("eclipse-zenoh").startswith("1.10.") else 1)' 2>/dev/null; }
if [[ -z "${PYTHON:-}" ]]; then
    if zenoh_ok python3; then
        PYTHON=python3
    else
        venv=$root/target/telemetry-venv
        if ! zenoh_ok "$venv/bin/python"; then
            echo "acl-test: installing eclipse-zenoh==1.10.2 into $venv"
            python3 -m venv "$venv"
            "$venv/bin/pip" install -q --disable-pip-version-check eclipse-zenoh==1.10.2
        fi
        PYTHON=$venv/bin/python
    fi
fi

if [[ -z "${WARL_BIN:-}" ]]; then
    cargo build --release -p warl
    WARL_BIN=$root/target/release/warl
fi
tmp=$(mktemp -d "${TMPDIR:-/tmp}/warl-acl.XXXXXX")
router_pid=''
cleanup() {
    [[ -n $router_pid ]] && kill "$router_pid" 2>/dev/null && wait "$router_pid" 2>/dev/null
    rm -rf "$tmp"
}
trap cleanup EXIT
# Random passwords, one user per role (the format zenoh's usrpwd dictionary_file expects).
pw() { "$PYTHON" -c 'import secrets; print(secrets.token_hex(12))'; }
{
    echo "learner:$(pw)"
    echo "curriculum:$(pw)"
    echo "actor:$(pw)"
    echo "dashboard:$(pw)"
} >"$tmp/credentials"
chmod 600 "$tmp/credentials"

# deploy/zenoh/router-acl.json5 as deployed, with this test's credentials file.
grep -q '"/etc/warl/credentials"' deploy/zenoh/router-acl.json5
sed "s#\"/etc/warl/credentials\"#\"$tmp/credentials\"#" deploy/zenoh/router-acl.json5 > "$tmp/router.json5"
port=$("$PYTHON" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
ep="tcp/127.0.0.1:$port"
"$WARL_BIN" router --zenoh-config "$tmp/router.json5" --listen "$ep" > "$tmp/router.log" 2>&1 &
router_pid=$!
for _ in $(seq 100); do
    if "$PYTHON" -c "import socket, sys; socket.create_connection(('127.0.0.1', $port), 0.2)" 2>/dev/null; then
        break
    fi
    kill -0 "$router_pid" 2>/dev/null || { echo "acl-test: warl router exited:"; cat "$tmp/router.log"; exit 1; }
    sleep 0.1
done

"$PYTHON" - "$ep" "$tmp/credentials" <<'EOF'
import json, queue, sys, time
import zenoh

ep, cred_path = sys.argv[1], sys.argv[2]
creds = dict(l.strip().split(":", 1) for l in open(cred_path) if l.strip())
run = "acl"
print(f"router: warl router at {ep}, ACL from deploy/zenoh/router-acl.json5, users {sorted(creds)}")

def client(user, password=None):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([ep]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/timeout_ms", "3000")
    c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    c.insert_json5("transport/auth/usrpwd/password", json.dumps(password or creds[user]))
    return zenoh.open(c)

results = []
def check(name, ok, detail=""):
    results.append(ok)
    print(f"{'PASS' if ok else 'FAIL'}  {name}{': ' + detail if detail else ''}")

# Publishers and observers are separate sessions: a session delivers its own puts to its own
# subscribers locally, without the router, so an observer must never be the publisher.
learner, actor, dashboard = client("learner"), client("actor"), client("dashboard")
observers = {"learner": client("learner"), "dashboard": client("dashboard")}
inbox = {who: queue.Queue() for who in observers}
subs = [sess.declare_subscriber(f"warl/{run}/**",
                                lambda smp, q=inbox[who]: q.put((str(smp.key_expr), smp.payload.to_bytes().decode())))
        for who, sess in observers.items()]
time.sleep(1.0)  # let the declarations reach the router

def received(marker, wait=1.5):
    """Which subscribers got a sample whose payload is `marker` (drains the queues)."""
    time.sleep(wait)
    got = set()
    for who, q in inbox.items():
        while True:
            try:
                _, payload = q.get_nowait()
            except queue.Empty:
                break
            if payload == marker:
                got.add(who)
    return got

policy, rollout = f"warl/{run}/policy", f"warl/{run}/rollouts/a1"
cases = [  # publisher, key, must be delivered
    ("actor", actor, policy, False),
    ("dashboard", dashboard, policy, False),
    ("learner", learner, policy, True),
    ("actor", actor, rollout, True),
    ("learner", learner, rollout, False),
]
for who, sess, key, allowed in cases:
    marker = f"{who}->{key}@{time.time()}"
    sess.put(key, marker)
    got = received(marker)
    if allowed:
        check(f"{who} publishes {key}: delivered", got == set(observers), f"received by {sorted(got)} subscribers")
    else:
        check(f"{who} publishes {key}: refused", got == set(), f"received by {sorted(got) or 'nobody'}")

try:
    bad = client("actor", "wrong-password")
    bad.close()
    check("wrong password: session refused", False, "session opened")
except Exception as e:  # zenoh.ZError
    check("wrong password: session refused", True, str(e).splitlines()[0].split(" at ")[0][:100])

for x in subs: x.undeclare()
for x in (learner, actor, dashboard, *observers.values()): x.close()
sys.exit(0 if all(results) else 1)
EOF
echo "acl-test: PASS ($(( $(date +%s) - t0 )) s)"
