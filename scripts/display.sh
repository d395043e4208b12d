#!/usr/bin/env bash
# Source this: makes sure DISPLAY points at a working X server, starting Xvfb on :99 if needed.
if [ -z "${DISPLAY:-}" ] || ! xdpyinfo -display "$DISPLAY" >/dev/null 2>&1; then
    export DISPLAY=:99
    if ! xdpyinfo -display :99 >/dev/null 2>&1; then
        Xvfb :99 -screen 0 1920x1080x24 -nolisten tcp >/dev/null 2>&1 &
        for _ in $(seq 50); do xdpyinfo -display :99 >/dev/null 2>&1 && break; sleep 0.1; done
    fi
fi
