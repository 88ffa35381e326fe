#!/usr/bin/env bash
# Install mikes on the robot's Raspberry Pi (run as root from a checkout):
#   sudo bash scripts/install.sh [--no-enable]
# Copies the checkout to /opt/mikes, runs setup.sh there (venv + package), creates the user
# `mikes` (in dialout), puts the config in /etc/mikes (an existing one is kept), the map in
# /etc/mikes/maps, the udev rules and the systemd unit, and enables the service.
set -euo pipefail
cd "$(dirname "$0")/.."
enable=1
[ "${1:-}" = "--no-enable" ] && enable=0
if [ "$(id -u)" -ne 0 ]; then
  echo "install.sh: run as root (sudo bash scripts/install.sh)" >&2
  exit 2
fi
prefix=/opt/mikes
mkdir -p "$prefix"
# the code (no venv, no outputs) into /opt/mikes
tar --exclude=./.venv --exclude=./.git --exclude=./out --exclude=./logs -cf - . | tar -C "$prefix" -xf -
bash "$prefix/scripts/setup.sh"

id mikes >/dev/null 2>&1 || useradd --system --home-dir /var/lib/mikes --create-home \
  --shell /usr/sbin/nologin mikes
usermod -a -G dialout mikes
install -d -o mikes -g mikes /var/lib/mikes /var/lib/mikes/out /var/lib/mikes/logs

install -d /etc/mikes /etc/mikes/maps
cp -n maps/* /etc/mikes/maps/ 2>/dev/null || true
if [ ! -f /etc/mikes/mikes.yaml ]; then
  # the shipped defaults, with the map, logs and pictures in their installed places; at boot
  # the service waits for the USB serial devices instead of exiting
  sed -e 's|^\(  path: \)"\{0,1\}maps/|\1/etc/mikes/maps/|' \
      -e 's|^log_dir: .*|log_dir: /var/lib/mikes/logs|' \
      -e 's|^\(  output_dir: \).*|\1/var/lib/mikes/out|' \
      -e 's|^\(  wait_for_devices: \).*|\1true|' \
      config/mikes.yaml > /etc/mikes/mikes.yaml
  echo "install.sh: wrote /etc/mikes/mikes.yaml (set web.token before serving the network)"
else
  echo "install.sh: kept the existing /etc/mikes/mikes.yaml"
fi

install -m 0644 scripts/99-mikes.rules /etc/udev/rules.d/99-mikes.rules
udevadm control --reload-rules && udevadm trigger --subsystem-match=tty || true
install -m 0644 scripts/mikes.service /etc/systemd/system/mikes.service
systemctl daemon-reload
if [ "$enable" -eq 1 ]; then
  systemctl enable --now mikes.service
  echo "install.sh: mikes enabled; logs: journalctl -u mikes -f, /var/lib/mikes/logs"
fi
