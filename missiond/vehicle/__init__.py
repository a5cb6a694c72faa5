"""The vehicle side of missiond: the USV SITL (`missiond.vehicle.sitl`), the autopilot adapter with LOS
guidance, and the ground-station link."""
