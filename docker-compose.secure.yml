{
  "services": {
    "plant": {
      "environment": {
        "TELEOP_ZENOH_SECURE": "/app/certs",
        "TELEOP_ZENOH_LISTEN": "tls/0.0.0.0:7447",
        "TELEOP_ZENOH_CONNECT": ""
      },
      "volumes": [
        "./certs:/app/certs:ro"
      ]
    },
    "link": {
      "environment": {
        "TELEOP_ZENOH_SECURE": "/app/certs",
        "TELEOP_ZENOH_LISTEN": "tls/0.0.0.0:7447",
        "TELEOP_ZENOH_CONNECT": "tls/plant:7447"
      },
      "volumes": [
        "./certs:/app/certs:ro"
      ]
    },
    "viewer": {
      "environment": {
        "TELEOP_ZENOH_SECURE": "/app/certs",
        "TELEOP_ZENOH_LISTEN": "tls/0.0.0.0:7447",
        "TELEOP_ZENOH_CONNECT": "tls/plant:7447,tls/link:7447"
      },
      "volumes": [
        "./certs:/app/certs:ro"
      ]
    },
    "operator": {
      "environment": {
        "TELEOP_ZENOH_SECURE": "/app/certs",
        "TELEOP_ZENOH_LISTEN": "tls/0.0.0.0:7447",
        "TELEOP_ZENOH_CONNECT": "tls/plant:7447,tls/link:7447,tls/viewer:7447"
      },
      "volumes": [
        "./certs:/app/certs:ro"
      ]
    }
  }
}
