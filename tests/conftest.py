import os

# Meshcat may serve on localhost; nothing may be downloaded.
os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
