#!/bin/sh
# Route the multicast groups trajlib uses (LCM 239.255.76.x, python-can udp_multicast
# 239.74.163.x) through loopback, so that nothing is sent to any other host.
# Needs root; without it, say so and carry on (the routes may already be there).
if [ "$(id -u)" != "0" ]; then
    echo "route-multicast: not root, leaving routes as they are" >&2
    exit 0
fi
ip link set lo multicast on
ip route replace 239.255.76.0/24 dev lo
ip route replace 239.74.163.0/24 dev lo
