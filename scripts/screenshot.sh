#!/bin/sh
# Renders a tamcal report.html to a PNG in headless Chromium, so that a person can look
# at it without a browser: scripts/screenshot.sh DIR/report.html [OUT.png] [HEIGHT]
# Installs Debian's chromium package first if it is missing (needs root or sudo).
set -eu
html=${1:?usage: screenshot.sh report.html [out.png] [height]}
out=${2:-${html%.html}.png}
height=${3:-6000}
if ! command -v chromium >/dev/null 2>&1; then
    sudo=""
    [ "$(id -u)" -eq 0 ] || sudo=sudo
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq chromium fonts-dejavu-core >/dev/null
fi
abs=$(cd "$(dirname "$html")" && pwd)/$(basename "$html")
chromium --headless --no-sandbox --disable-gpu --hide-scrollbars \
    --window-size=1000,"$height" --screenshot="$out" "file://$abs" 2>/dev/null
echo "wrote $out"
