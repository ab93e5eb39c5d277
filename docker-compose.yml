{
  "name": "teleop",
  "services": {
    "plant": {
      "build": ".",
      "image": "teleop:latest",
      "command": [
        "teleop",
        "plant",
        "--clock",
        "realtime",
        "--rate",
        "100.0",
        "--physics-rate=1000.0",
        "--max-age=2.0",
        "--max-gap=0.2",
        "--max-future=0.05",
        "--max-seq-jump=1000",
        "--report",
        "/app/recordings/paper-under-compose/plant_report.json",
        "--prefix",
        "teleop/baxter"
      ],
      "environment": {
        "TELEOP_ZENOH_LISTEN": "tcp/0.0.0.0:7447",
        "TELEOP_ZENOH_CONNECT": ""
      },
      "volumes": [
        "./recordings:/app/recordings"
      ],
      "depends_on": [],
      "restart": "no"
    },
    "link": {
      "build": ".",
      "image": "teleop:latest",
      "command": [
        "teleop",
        "link",
        "--clock",
        "realtime",
        "--rate",
        "100.0",
        "--seed",
        "0",
        "--set",
        "delay_s=0.9",
        "--report",
        "/app/recordings/paper-under-compose/link_report.json",
        "--states",
        "direct",
        "--prefix",
        "teleop/baxter"
      ],
      "environment": {
        "TELEOP_ZENOH_LISTEN": "tcp/0.0.0.0:7447",
        "TELEOP_ZENOH_CONNECT": "tcp/plant:7447"
      },
      "volumes": [
        "./recordings:/app/recordings"
      ],
      "depends_on": [
        "plant"
      ],
      "restart": "no"
    },
    "viewer": {
      "build": ".",
      "image": "teleop:latest",
      "command": [
        "teleop",
        "viewer",
        "--clock",
        "realtime",
        "--save",
        "/app/recordings/paper-under-compose/recording.rrd",
        "--prefix",
        "teleop/baxter"
      ],
      "environment": {
        "TELEOP_ZENOH_LISTEN": "tcp/0.0.0.0:7447",
        "TELEOP_ZENOH_CONNECT": "tcp/plant:7447,tcp/link:7447"
      },
      "volumes": [
        "./recordings:/app/recordings"
      ],
      "depends_on": [
        "plant",
        "link"
      ],
      "restart": "no"
    },
    "operator": {
      "build": ".",
      "image": "teleop:latest",
      "command": [
        "teleop",
        "operator",
        "--clock",
        "realtime",
        "--trace",
        "/app/recordings/paper-under-compose/operator_timeseries.csv",
        "--stats",
        "/app/recordings/paper-under-compose/operator_stats.json",
        "--states",
        "direct",
        "--prefix",
        "teleop/baxter"
      ],
      "environment": {
        "TELEOP_ZENOH_LISTEN": "tcp/0.0.0.0:7447",
        "TELEOP_ZENOH_CONNECT": "tcp/plant:7447,tcp/link:7447,tcp/viewer:7447"
      },
      "volumes": [
        "./recordings:/app/recordings"
      ],
      "depends_on": [
        "plant",
        "link",
        "viewer"
      ],
      "restart": "no"
    }
  }
}
