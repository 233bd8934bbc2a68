# Sourced by the scripts that run Python from PyPI: `pinned_venv VENV REQUIREMENTS NAME`
# creates VENV and installs the pinned REQUIREMENTS into it, again whenever that file changes
# (a copy is kept in VENV), and prints nothing else when it is current.
pinned_venv() {
    local venv=$1 req=$2 name=$3
    if ! cmp -s "$req" "$venv/requirements.txt" 2>/dev/null; then
        echo "$name: installing $(grep -v '^#' "$req" | tr '\n' ' ')into $venv" >&2
        python3 -m venv "$venv"
        "$venv/bin/pip" install -q --disable-pip-version-check -r "$req"
        cp "$req" "$venv/requirements.txt"
    fi
}
