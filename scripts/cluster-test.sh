#!/usr/bin/env bash
# The docker-compose cluster, tested for real on this machine (Docker Engine + compose):
#   1. up with 2 actors               -> training iterations advance
#   2. --scale actor=3 mid-run        -> the learner logs the join; a metrics line lists 3 actors
#   3. docker kill one actor          -> the learner notices (`actor left`) and iterations go on
#   4. docker network disconnect one actor -> the learner proceeds without it;
#      reconnect                      -> it rejoins (listed in `actors` again)
#   5. restart the learner container  -> `resumed from checkpoint` with the iteration kept,
#      and training continues from it
# Prints PASS/FAIL per check, exits non-zero on any failure, and always removes its
# containers, network and volume (compose project warl-ct-<pid>).
#
#   scripts/cluster-test.sh                      # builds the binary and the scratch image
#   WARL_BIN=target/release/warl scripts/cluster-test.sh   # pack this binary, no cargo
#   WARL_SKIP_IMAGE=1 scripts/cluster-test.sh    # use an existing warl:local
#
# It uses deploy/train/small.toml (tiny network, 4 s rollout timeout, --envs 8) and mounts a
# host directory as /runs (instead of the named volume) so metrics.jsonl can be read here.
set -uo pipefail
cd "$(dirname "$0")/.."
root=$PWD
T0=$(date +%s)

if docker compose version >/dev/null 2>&1; then
    COMPOSE=(docker compose)
elif command -v docker-compose >/dev/null; then
    COMPOSE=(docker-compose)
else
    echo "cluster-test: neither 'docker compose' nor 'docker-compose' found" >&2
    exit 1
fi

export WARL_IMAGE=${WARL_IMAGE:-warl:local}
if [[ -z "${WARL_SKIP_IMAGE:-}" ]]; then
    deploy/build-scratch-image.sh || { echo "cluster-test: image build failed" >&2; exit 1; }
fi

proj=warl-ct-$$
tmp=$(mktemp -d "${TMPDIR:-/tmp}/warl-cluster.XXXXXX")
mkdir -p "$tmp/runs"
run=cluster
metrics=$tmp/runs/$run/metrics.jsonl
net=${proj}_warl
cat >"$tmp/override.yml" <<EOF
version: "3.8"
services:
  learner:
    volumes: ["$tmp/runs:/runs"]
  curriculum:
    volumes: ["$tmp/runs:/runs"]
EOF
export WARL_RUN=$run WARL_ENVS=8 WARL_ITERATIONS=1000000 WARL_TASK=reach
export WARL_TRAIN_CONFIG=$root/deploy/train/small.toml
export WARL_ROUTER_PUBLISH=127.0.0.1::7447   # an ephemeral host port: no clash with a real router
dc() { "${COMPOSE[@]}" -p "$proj" -f deploy/docker-compose.yml -f "$tmp/override.yml" "$@"; }

cleanup() {
    local rc=$?
    if [[ -n "${KEEP_LOGS:-}" ]]; then dc logs --no-color >"$KEEP_LOGS" 2>&1; fi
    dc down -v --remove-orphans -t 5 >/dev/null 2>&1
    rm -rf "$tmp"
    exit $rc
}
trap cleanup EXIT
trap 'exit 130' INT TERM

log() { printf '[%4ds] %s\n' $(( $(date +%s) - T0 )) "$*"; }
# One container's logs as plain text (NO_COLOR is set, but strip escapes anyway).
clog() { docker logs "$@" 2>&1 | sed 's/\x1b\[[0-9;]*m//g'; }
# has_log CONTAINER TEXT [docker logs options]: the container's log contains TEXT.
has_log() { local c=$1 text=$2; shift 2; clog "$@" "$c" | grep -F -- "$text" >/dev/null; }
learner_c() { dc ps -q learner | head -n1; }
actor_cs() { dc ps -q actor; }
# An actor's id: <container hostname>-<pid>; the binary is the entrypoint, so pid 1.
actor_id() { echo "$(docker inspect -f '{{.Config.Hostname}}' "$1")-1"; }
# Metrics queries: lines, last iteration, last line's actors, "a line after line N matches".
m_lines() { [[ -f $metrics ]] && wc -l <"$metrics" || echo 0; }
m_last_iter() { tail -n1 "$metrics" 2>/dev/null | python3 -c 'import json,sys; print(json.loads(sys.stdin.read())["iteration"])' 2>/dev/null || echo -1; }
# m_find FROM_LINE PY_EXPR: prints the first metrics line after FROM_LINE where PY_EXPR
# (over m = the line's JSON) holds, as "iteration actors..."; fails if none.
m_find() {
    python3 - "$metrics" "$1" "$2" <<'EOF'
import json, sys
path, start, expr = sys.argv[1], int(sys.argv[2]), sys.argv[3]
try:
    lines = open(path).read().splitlines()
except OSError:
    sys.exit(1)
for line in lines[start:]:
    try:
        m = json.loads(line)
    except ValueError:
        continue
    if eval(expr, {}, {"m": m}):
        print(m["iteration"], " ".join(m["actors"]))
        sys.exit(0)
sys.exit(1)
EOF
}
# wait_for TIMEOUT_S CMD...: retries CMD every 0.5 s.
wait_for() {
    local until=$(( $(date +%s) + $1 )); shift
    while (( $(date +%s) < until )); do
        "$@" >/dev/null 2>&1 && return 0
        sleep 0.5
    done
    "$@"
}

declare -a RESULTS=()
FAILED=0
record() { # name status seconds detail
    RESULTS+=("$(printf '%-4s %-44s %4ss  %s' "$2" "$1" "$3" "$4")")
    [[ $2 == PASS ]] || FAILED=1
    log "$2: $1 ($3 s) $4"
}
dump() {
    echo "---- learner log (tail)"; clog "$(learner_c)" | grep -v PROFILE | tail -n 25
    echo "---- metrics (tail)"; tail -n 3 "$metrics" 2>/dev/null | cut -c1-300
}

# ---------------------------------------------------------------- 1. up with 2 actors
t=$(date +%s)
log "compose up: router, learner, curriculum, 2 actors (project $proj)"
dc up -d --scale actor=2 2>&1 | grep -v "^WARNING: The Docker Engine"
if wait_for 120 m_find 0 'len(m["actors"]) == 2 and m["iteration"] >= 5'; then
    record "up, 2 actors: iterations advance" PASS $(( $(date +%s) - t )) \
        "iteration $(m_last_iter), actors: $(m_find 0 'len(m["actors"]) == 2' | cut -d' ' -f2-)"
else
    record "up, 2 actors: iterations advance" FAIL $(( $(date +%s) - t )) "no iteration with 2 actors"; dump
fi

# ---------------------------------------------------------------- 2. scale to 3
t=$(date +%s)
before=$(actor_cs | sort)
from=$(m_lines)
dc up -d --no-recreate --scale actor=3 2>&1 | grep -v "^WARNING: The Docker Engine"
new_c=$(comm -13 <(echo "$before") <(actor_cs | sort) | head -n1)
if [[ -n $new_c ]]; then
    new_id=$(actor_id "$new_c")
    if wait_for 60 m_find "$from" "len(m['actors']) == 3 and '$new_id' in m['actors']" \
        && has_log "$(learner_c)" "actor joined actor=$new_id"; then
        record "--scale actor=3: join logged, 3 actors used" PASS $(( $(date +%s) - t )) \
            "new $new_id; iteration $(m_find "$from" "len(m['actors']) == 3" | cut -d' ' -f1) lists 3 actors"
    else
        record "--scale actor=3: join logged, 3 actors used" FAIL $(( $(date +%s) - t )) "new actor $new_id not used"; dump
    fi
else
    record "--scale actor=3: join logged, 3 actors used" FAIL $(( $(date +%s) - t )) "no new container"
fi

# ---------------------------------------------------------------- 3. kill one actor
t=$(date +%s)
victim=$(comm -12 <(echo "$before") <(actor_cs | sort) | head -n1)
vid=$(actor_id "$victim")
lc=$(learner_c)
i0=$(m_last_iter)
docker kill "$victim" >/dev/null
from=$(m_lines)
if wait_for 40 has_log "$lc" "actor left actor=$vid" \
    && wait_for 40 m_find "$from" "m['iteration'] >= $i0 + 3 and '$vid' not in m['actors']"; then
    state=$(docker inspect -f '{{.State.Status}}, restarts={{.RestartCount}}' "$victim")
    record "docker kill actor: learner goes on" PASS $(( $(date +%s) - t )) \
        "killed $vid at iteration $i0, 'actor left' logged, iteration $(m_last_iter) without it (killed container: $state)"
else
    record "docker kill actor: learner goes on" FAIL $(( $(date +%s) - t )) "killed $vid at $i0"; dump
fi

# ---------------------------------------------------------------- 4. network cut and rejoin
t=$(date +%s)
cut_c=${new_c:-$(actor_cs | head -n1)}
cut_id=$(actor_id "$cut_c")
joins0=$(clog "$lc" | grep -c "actor joined actor=$cut_id")
docker network disconnect "$net" "$cut_c"
log "disconnected $cut_id from $net"
if wait_for 45 has_log "$lc" "actor left actor=$cut_id"; then
    from=$(m_lines)
    i0=$(m_last_iter)
    if wait_for 30 m_find "$from" "m['iteration'] >= $i0 + 3 and '$cut_id' not in m['actors']"; then
        record "network disconnect: learner proceeds" PASS $(( $(date +%s) - t )) \
            "'actor left actor=$cut_id' logged after $(( $(date +%s) - t )) s; iteration $(m_last_iter) without it"
    else
        record "network disconnect: learner proceeds" FAIL $(( $(date +%s) - t )) "no progress without $cut_id"; dump
    fi
else
    record "network disconnect: learner proceeds" FAIL $(( $(date +%s) - t )) "learner never dropped $cut_id"; dump
fi
t=$(date +%s)
from=$(m_lines)
docker network connect "$net" "$cut_c"
log "reconnected $cut_id"
if wait_for 90 m_find "$from" "'$cut_id' in m['actors']"; then
    joins1=$(clog "$lc" | grep -c "actor joined actor=$cut_id")
    record "network reconnect: actor rejoins" PASS $(( $(date +%s) - t )) \
        "iteration $(m_find "$from" "'$cut_id' in m['actors']" | cut -d' ' -f1) uses $cut_id again ('actor joined' logged $joins0 -> $joins1 times)"
else
    record "network reconnect: actor rejoins" FAIL $(( $(date +%s) - t )) "$cut_id not used again"; dump
    echo "---- $cut_id log (tail)"; clog "$cut_c" | grep -v PROFILE | tail -n 20
fi

# ---------------------------------------------------------------- 5. restart the learner
# Last, because a learner restart stalls training while the actors keep running (see 5b).
t=$(date +%s)
i0=$(m_last_iter)
# stop + start (what `docker restart` does), reading the last metrics line in between.
docker stop -t 60 "$lc" >/dev/null
i_stop=$(m_last_iter)   # the last iteration the old process completed
stopped=$(clog "$lc" | grep -o 'checkpoint written iteration=[0-9]*' | tail -n1)
since=$(date +%s)
from=$(m_lines)
docker start "$lc" >/dev/null
if wait_for 60 has_log "$lc" "resumed from checkpoint" --since "$since"; then
    resumed=$(clog --since "$since" "$lc" | grep -o 'resumed from checkpoint iteration=[0-9]*' | head -n1)
    if [[ $resumed == "resumed from checkpoint iteration=$(( i_stop + 1 ))" ]]; then
        record "restart learner: resumes, iteration kept" PASS $(( $(date +%s) - t )) \
            "last metrics iteration $i_stop, '$stopped' -> '$resumed'"
    else
        record "restart learner: resumes, iteration kept" FAIL $(( $(date +%s) - t )) \
            "last metrics iteration $i_stop, '$stopped' -> '$resumed' (expected iteration=$(( i_stop + 1 )))"
    fi
else
    record "restart learner: resumes, iteration kept" FAIL $(( $(date +%s) - t )) "no 'resumed from checkpoint'"; dump
fi
t=$(date +%s)
if wait_for 45 m_find "$from" "True"; then
    first=$(m_find "$from" "True" | cut -d' ' -f1)
    if (( first == i_stop + 1 )); then
        record "restart learner: training continues" PASS $(( $(date +%s) - t )) \
            "first iteration after the restart: $first ($(m_last_iter) now)"
    else
        record "restart learner: training continues" FAIL $(( $(date +%s) - t )) \
            "first iteration after the restart $first, expected $(( i_stop + 1 ))"
    fi
else
    record "restart learner: training continues" FAIL $(( $(date +%s) - t )) \
        "no iteration in 45 s: the resumed learner republishes policy version $(( i_stop + 1 )), which the running actors already used and ignore"
    # The operator's workaround until that is fixed: restart the actors too.
    t=$(date +%s)
    from=$(m_lines)
    dc restart -t 10 actor >/dev/null 2>&1
    if wait_for 60 m_find "$from" "m['iteration'] == $(( i_stop + 1 ))"; then
        record "  workaround: restart actors -> continues" PASS $(( $(date +%s) - t )) \
            "iteration $(( i_stop + 1 )) done after 'restart actor' ($(m_last_iter) now)"
    else
        record "  workaround: restart actors -> continues" FAIL $(( $(date +%s) - t )) "still stalled"; dump
    fi
fi

# Health probes (informational; the first runs 30 s after a container starts).
health=$(for c in $(dc ps -q); do docker inspect -f '{{.Name}}={{if .State.Health}}{{.State.Health.Status}}{{else}}-{{end}}' "$c"; done | sed "s#^/${proj}_##" | sort | tr '\n' ' ')
echo
echo "cluster-test summary ($(( $(date +%s) - T0 )) s total, compose: ${COMPOSE[*]}, image $WARL_IMAGE):"
printf '  %s\n' "${RESULTS[@]}"
echo "  metrics: $(m_lines) iterations logged, last $(m_last_iter)"
echo "  health: $health"
(( FAILED == 0 )) && echo "cluster-test: PASS" || echo "cluster-test: FAIL"
exit $FAILED
