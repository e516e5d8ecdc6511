# Forbal Console: the backend (owns the robot) and the operator console (web UI), one image.
#
#   FORBAL_TOKEN=$(openssl rand -hex 16) docker compose up --build
#   open http://localhost:8080
#
# The backend listens on all interfaces inside its container, which it refuses without an
# operator token (anyone on the network could move the arm): set FORBAL_TOKEN. The console gets
# the same token and passes it on; it reaches the backend by its service name, which the backend
# must accept as a Host (--allowed-host backend; other names get 421, against DNS rebinding).
# Runs and programs live in the `forbal-data` volume.
# Defaults: the simulated Forbal-2. For the real arm see the hardware variant at the end.

services:
  backend:
    build: .
    image: forbal-console:latest
    command: ["forbal", "serve", "--host", "0.0.0.0", "--port", "8000", "--data", "/data", "--allowed-host", "backend"]
    environment:
      FORBAL_TOKEN: "${FORBAL_TOKEN:?set FORBAL_TOKEN (at least 8 characters)}"
      FORBAL_ROBOT: "${FORBAL_ROBOT:-forbal2}"
      FORBAL_DRIVER: "sim"
    volumes:
      - "forbal-data:/data"
    ports:
      - "8000:8000"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=3)"]
      interval: "10s"
      timeout: "5s"
      retries: 5
      start_period: "15s"
    restart: "unless-stopped"

  frontend:
    image: forbal-console:latest
    command: ["forbal", "console", "--backend", "http://backend:8000", "--host", "0.0.0.0", "--port", "8080"]
    environment:
      FORBAL_TOKEN: "${FORBAL_TOKEN:?set FORBAL_TOKEN (at least 8 characters)}"
    ports:
      - "8080:8080"
    depends_on:
      backend:
        condition: "service_healthy"
    healthcheck:
      # The console is up and its backend answers (the console's own link to it).
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/', timeout=3); urllib.request.urlopen('http://backend:8000/api/health', timeout=3)"]
      interval: "10s"
      timeout: "5s"
      retries: 5
      start_period: "15s"
    restart: "unless-stopped"

volumes:
  forbal-data: {}

# ---------------------------------------------------------------------------------------------
# Hardware variant: the real arm on a U2D2 at /dev/ttyUSB0 (docs/hardware.md: IDs, baud, the
# FTDI latency timer). Replace the `backend` service above with this one (uncomment it):
#
#  backend:
#    build: .
#    image: forbal-console:latest
#    command: ["forbal", "serve", "--host", "0.0.0.0", "--port", "8000", "--data", "/data", "--allowed-host", "backend", "--driver", "dynamixel", "--serial-port", "/dev/ttyUSB0"]
#    devices:
#      - "/dev/ttyUSB0:/dev/ttyUSB0"
#    group_add:
#      - "dialout"
#    environment:
#      FORBAL_TOKEN: "${FORBAL_TOKEN:?set FORBAL_TOKEN (at least 8 characters)}"
#      FORBAL_ROBOT: "${FORBAL_ROBOT:-forbal2}"
#      FORBAL_BAUD: "1000000"
#    volumes:
#      - "forbal-data:/data"
#    ports:
#      - "8000:8000"
#    healthcheck:
#      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=3)"]
#      interval: "10s"
#      timeout: "5s"
#      retries: 5
#      start_period: "15s"
#    restart: "unless-stopped"
