"""mowerd-mqtt: mowerd's state, pose, faults and runs on an MQTT broker, commands from it
(docs/mqtt.md)."""
