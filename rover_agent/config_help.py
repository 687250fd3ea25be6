"""One line of help per setting (``FIELD_HELP``), for the daemon's flags: ``rover-agent run
--help`` lists every setting of ``config.RoverConfig`` with it."""

from __future__ import annotations

from . import maps

FIELD_HELP: dict[str, str] = {
    "id": "this rover's name, unique in the swarm",
    "team": "sub-team; coverage is shared within a team only",
    "role": "explorer, or dd_blocker (drawn to disabling devices that repel everyone else)",
    "sw_lat": "field south-west corner latitude (degrees)",
    "sw_lon": "field south-west corner longitude (degrees)",
    "ne_lat": "field north-east corner latitude (degrees)",
    "ne_lon": "field north-east corner longitude (degrees)",
    "home_lat": "home/rally point latitude (default: field centre)",
    "home_lon": "home/rally point longitude (default: field centre)",
    "control_rate_hz": "control loop rate (Hz)",
    "K": ("basis modes per axis, the same on every rover (16, the most a STATE carries, serves up to 63 rovers; "
          "fewer, 10 as in the paper, save traffic and blur the drawing)"),
    "horizon": "controller look-ahead in rollout steps of 1 s (replanned every tick)",
    "max_speed": "top ground speed (m/s)",
    "dropout_s": "a peer silent this long drops out of the team's coverage",
    "telemetry_timeout_s": "hold when vehicle telemetry is older than this (s)",
    "target_ttl_s": "hold when the target is older than this (s); unset: targets persist",
    "fence_lookahead_s": "geofence look-ahead: motion that would cross a wall within this time is clipped (s)",
    "home_tolerance_m": "a recalled rover within this distance of home holds (m)",
    "obstacles": 'buildings as JSON [{"id": ID, "polygon": [[lat, lon], ...]}] (the team\'s initial set)',
    "safety_radius": "rover centres never come closer than this to each other (m)",
    "obstacle_clearance": "rover centres keep this far from a building's walls (m)",
    "driver": "vehicle driver: sim (embedded simulated rover) or mavsdk",
    "mavlink_url": "MAVLink connection for the mavsdk driver",
    "mavlink_set_rates": ("mavsdk driver: ask the vehicle for positions at the control rate and for the streams the "
                          "driver does not read at 1 Hz (false: keep the autopilot's rates, for a link other programs read)"),
    "sim_time_scale": "simulated seconds per wall second (sim driver only)",
    "http_host": "operator API address",
    "http_port": "operator API port",
    "gossip": "join the swarm: on, off, or auto (when a key, insecure or a gossip network is configured)",
    "gossip_group": "UDP multicast group of the swarm",
    "gossip_port": "UDP port of the swarm",
    "gossip_interface": ("IPv4 address or name of the interface the swarm is on (0.0.0.0: the routed one; "
                         "127.0.0.1 for a local swarm)"),
    "gossip_ttl": "multicast TTL (1: the local network only)",
    "gossip_peers": "HOST:PORT,HOST:PORT: unicast to these peers instead of multicast (networks without multicast); "
                    "a DNS name means every address it resolves to, re-resolved every few seconds",
    "gossip_fanout": ("unicast only: send the state heartbeat to the peers near this rover and this many more in turn, "
                      "so each peer hears it at least every ceil(N/F) heartbeats (0: every peer every time)"),
    "gossip_fanout_near_m": ("with gossip_fanout: peers that may be this close get every heartbeat (m; default: the local "
                             "planner's reach, safety radius + 2 x top speed x (3 s look-ahead + a control and a "
                             "heartbeat period))"),
    "gossip_rate_hz": "rate of this rover's state heartbeat to the swarm (Hz)",
    "gossip_receive_interval_s": ("while swarm messages keep coming, read them in batches this often (s; 0: each as it "
                                  "arrives); fewer wakeups for at most this much delay, read in the control tick's wakeup where "
                                  "the tick's period divides it"),
    "swarm_key": "64 hex digits (32 bytes) authenticating swarm messages",
    "token": "bearer token of the operator API (16+ characters)",
    "insecure": "allow running gossip and API without key/token (bench use only)",
    "tls": "off, or self-signed: serve HTTPS/WSS with a key and certificate made in state_dir on first start",
    "tls_cert": "PEM certificate (chain) to serve the operator API over HTTPS/WSS (with tls_key)",
    "tls_key": "PEM private key of tls_cert",
    "allowed_origins": ("comma-separated browser origins allowed on the operator websocket, e.g. https://tablet.local:8443 "
                        "(empty: only pages this rover serves)"),
    "detection_rules": "comma-separated KIND=ee|dd: a detection of that kind becomes an easter egg or a disabling device",
    "map_image": ("the field's map: a PNG or JPEG whose edges are the field's corners "
                  f"(at most {maps.MAP_IMAGE_MAX_BYTES // maps.MiB} MiB)"),
    "map_tiles": ("the field's map as an offline raster tile archive, MBTiles or PMTiles "
                  f"(at most {maps.MAP_TILES_MAX_BYTES // maps.MiB // 1024} GiB)"),
    "state_dir": "where state, mission log and status live (default: $XDG_STATE_HOME/rover-agent/ID)",
    "log_format": "text (human-readable) or json (one object per line)",
    "log_level": "debug, info, warning or error",
    "trajectory_hz": "mission-log trajectory sample rate (Hz)",
}
