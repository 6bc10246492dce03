#!/usr/bin/env bash
# ./run.sh [main-job args]   set everything up (idempotent), then run the main job
# ./run.sh test [pytest args] set everything up, then run the test suite
# ./run.sh setup              only set up: .venv with the pinned requirements, colcon build
# ./run.sh shell              a shell with the environment (venv, install/, ros2run on PATH)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"

setup() {
    local stamp="$VENV/.requirements.sha256" want
    want="$(sha256sum requirements.txt | cut -d' ' -f1)"
    if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
        echo "[setup] creating $VENV with the pinned requirements (about a minute)"
        "$PY" -m venv "$VENV"
        if ! { "$VENV/bin/python" -m pip install --upgrade 'pip<27' &&
               "$VENV/bin/python" -m pip install 'setuptools>=77.0.3,<80' wheel &&
               "$VENV/bin/python" -m pip install -r requirements.txt; } \
               > "$ROOT/log/pip-install.txt" 2>&1; then
            tail -n 30 "$ROOT/log/pip-install.txt"
            echo "[setup] pip install failed (full log: log/pip-install.txt)" >&2
            exit 1
        fi
        echo "$want" > "$stamp"
    fi
    set +u
    # shellcheck disable=SC1091
    source "$VENV/bin/activate"
    set -u
    echo "[setup] colcon build --symlink-install"
    # the ament_cmake package (acrl_interfaces) finds CMake configs and ament resources in the
    # venv, where the wheels put them
    CMAKE_PREFIX_PATH="$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}" \
    AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" \
    colcon build --symlink-install --event-handlers console_cohesion- summary- \
        > "$ROOT/log/colcon-build.txt" 2>&1 || { cat "$ROOT/log/colcon-build.txt"; exit 1; }
}

activate() {
    set +u  # colcon's setup scripts read unset variables
    # shellcheck disable=SC1091
    source "$VENV/bin/activate"
    # shellcheck disable=SC1091
    source "$ROOT/install/setup.bash"
    set -u
    export AMENT_PREFIX_PATH="$AMENT_PREFIX_PATH:$VENV"
    export PATH="$ROOT/scripts:$PATH"
}

mkdir -p "$ROOT/log"
cmd="${1:-main}"
case "$cmd" in
    setup) setup ;;
    test)
        shift; setup; activate
        exec python -m pytest "$@" ;;
    shell)
        setup; activate
        # ~/.bashrc may put another python first on PATH (pyenv): restore ours after it
        rc="$ROOT/log/shellrc"
        {
            echo '[ -f ~/.bashrc ] && source ~/.bashrc'
            echo "source '$VENV/bin/activate'"
            echo "export PATH='$ROOT/scripts':\"\$PATH\""
        } > "$rc"
        exec bash --rcfile "$rc" -i ;;
    main)
        [ $# -gt 0 ] && shift
        setup; activate
        exec python -m gail_trainer.pipeline.main_job "$@" ;;
    *)
        setup; activate
        exec python -m gail_trainer.pipeline.main_job "$@" ;;
esac
