# lithoscand's configuration (docs/configuration.md lists every key). Relative paths are relative to
# this file's folder. Flags override: --listen HOST:PORT, --storage DIR, --profile FILE.
profile: sim-confocal.yaml        # the instrument: which back end serves each hal role
storage: ../runs                  # run folders (runs/<id>/) and the run store (lithoscand.db)
listen: 127.0.0.1:8470            # a non-loopback address needs a token
token: ""                         # bearer token for every route but /healthz (or token_file: FILE)
limits:
  max_body_bytes: 1048576         # larger request bodies get 413
  threads: 96                     # HTTP workers; every open connection (and event stream) holds one
  max_streams: 64                 # concurrent event streams (more get 503)
engine:
  queue_capacity: 8               # slices between acquisition and storage
  queue_timeout_ms: 60000         # storage slower than this for one slice fails the run
  fsync: true
processing:
  queue_capacity: 16              # stored slices waiting for processing
  queue_timeout_ms: 60000         # processing slower than this for one slice fails the run
