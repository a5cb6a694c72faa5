# missiond beside an Eclipse Zenoh router on a private network.
# Build context is the project root: `docker compose -f docker/compose.yaml up --build`.
name: missiond

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/zenohd.json5"]
    volumes:
      - ./zenohd.json5:/etc/zenoh/zenohd.json5:ro
    networks: [mission]
    restart: unless-stopped

  missiond:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    depends_on: [zenoh]
    command:
      - run
      - /etc/missiond/default.toml
      - --log-format=json
      - --set=mission.state_dir="/var/lib/missiond"
      - --set=zenoh.mode="client"
      - --set=zenoh.listen=[]
      - --set=zenoh.connect=["tcp/zenoh:7447"]
    volumes:
      - missiond-state:/var/lib/missiond
    networks: [mission]
    restart: on-failure

networks:
  mission:
    internal: true

volumes:
  missiond-state:
