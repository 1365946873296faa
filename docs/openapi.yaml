# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscand's HTTP/JSON API (docs/api.md explains it in prose). A test compares the paths and methods
# here with the routes the server really has (tests/integration/test_daemon_api.cpp).
openapi: 3.0.3
info:
  title: lithoscand
  version: v1
  description: >
    The Lithoscan acquisition daemon: devices and properties, the run queue, run documents as
    Server-Sent Events, the live view, run folder downloads, health and metrics. Errors are JSON
    {"error": {"code", "message", ...}}; `code` is a stable name (invalid_argument, parse_error,
    not_found, busy, read_only, unknown_property, unauthorized, no_route, resource_exhausted, ...).
  license: {name: GPL-3.0-or-later}
servers:
  - url: http://127.0.0.1:8470
security:
  - bearer: []
components:
  securitySchemes:
    bearer: {type: http, scheme: bearer, description: "Required on every route but /healthz when the daemon has a token."}
  parameters:
    id: {name: id, in: path, required: true, schema: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"}, description: "Run id"}
    device: {name: device, in: path, required: true, schema: {type: string}, description: "Device name from the profile"}
    property: {name: property, in: path, required: true, schema: {type: string}, description: "Property name"}
  responses:
    Error:
      description: A typed error.
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
  schemas:
    Error:
      type: object
      required: [error]
      properties:
        error:
          type: object
          required: [code, message]
          properties:
            code: {type: string}
            message: {type: string}
            allowed: {type: array, items: {}}
            lower: {type: number}
            upper: {type: number}
            constraint: {type: string}
    Property:
      type: object
      required: [name, type, value]
      properties:
        name: {type: string}
        type: {type: string, enum: [boolean, integer, real, text]}
        unit: {type: string}
        value: {}
        description: {type: string}
        read_only: {type: boolean}
        pre_init_only: {type: boolean}
        constraint: {type: string}
        allowed: {type: array, items: {}}
        lower: {type: number}
        upper: {type: number}
    Device:
      type: object
      properties:
        name: {type: string}
        role: {type: string}
        backend: {type: string}
        initialized: {type: boolean}
        locked_for_run: {type: boolean}
        errors: {type: integer}
        counters: {type: object, additionalProperties: {type: number}, description: "the back end's own counters (frames, packets, retries ...)"}
        properties: {type: array, items: {$ref: "#/components/schemas/Property"}}
    QueueCounters:
      type: object
      properties:
        depth: {type: integer}
        high_water: {type: integer}
        capacity: {type: integer}
        pushed: {type: integer}
        popped: {type: integer}
        dropped: {type: integer}
        push_timeouts: {type: integer}
    Run:
      type: object
      description: "A z-stack run has slices_planned / slices_stored; a laser scan (kind laser_scan) sectors_planned / sectors_stored / stations_planned instead"
      required: [id, kind, state, progress, counters, timings]
      properties:
        id: {type: string}
        name: {type: string}
        kind: {type: string, enum: [zstack, laser_scan]}
        state: {type: string, enum: [queued, running, paused, done, failed, aborted, interrupted]}
        created: {type: string, format: date-time}
        started: {type: string, format: date-time, nullable: true}
        ended: {type: string, format: date-time, nullable: true}
        slices_planned: {type: integer}
        slices_stored: {type: integer}
        sectors_planned: {type: integer, description: "Laser scans: stations x sectors of a sweep (corrected from the first stored sector)"}
        sectors_stored: {type: integer, description: "Laser scans: sectors durable (PLY file fsync'd and renamed into place) and journalled"}
        stations_planned: {type: integer}
        resumes: {type: integer, description: "How often the run was continued after the daemon stopped"}
        reason: {type: object, nullable: true, properties: {code: {type: string}, message: {type: string}}}
        folder: {type: string, description: "runs/<id>, relative to the daemon's storage"}
        plan: {type: object}
        progress:
          type: object
          properties:
            fraction: {type: number}
            slices_acquired: {type: integer}
            slices_stored: {type: integer}
            slices_planned: {type: integer}
            sectors_acquired: {type: integer}
            sectors_stored: {type: integer}
            sectors_planned: {type: integer}
        counters:
          type: object
          description: "retries, frames_dropped (0), acquisition_queue and processing_queue (QueueCounters), and at the end the engine's counters (bytes_written, queue_high_water, ...)"
        timings:
          type: object
          description: "elapsed_s and slices_per_s while running; at the end wall_s and per-stage statistics (acquire_slice, queue_wait, write_slice, acquired_to_stored)"
        processing:
          type: object
          description: "steps, slices_consumed, queue, results (one per step and channel: files, state, reason)"
        links: {type: object}
    Plan:
      description: "A z-stack or a laser-scan plan (docs/configuration.md#plans); unknown fields are refused"
      oneOf:
        - {$ref: "#/components/schemas/ZStackPlan"}
        - {$ref: "#/components/schemas/LaserScanPlan"}
    ZStackPlan:
      type: object
      required: [settings, zstack]
      additionalProperties: false
      properties:
        kind: {type: string, enum: [zstack], description: "The default"}
        name: {type: string}
        settings: {type: object}
        zstack: {type: object}
        processing: {type: array, items: {type: string}}
        time_scale: {type: number}
        resume: {type: boolean}
        output: {type: array, items: {type: string, enum: [ome-tiff, ome-zarr]}, description: "Stack files; ome-tiff is always written and must be listed; default [ome-tiff]"}
    LaserScanPlan:
      type: object
      required: [kind, stations]
      additionalProperties: false
      properties:
        kind: {type: string, enum: [laser_scan]}
        name: {type: string}
        settings: {type: object, description: "Scanner properties (h_step_deg, v_step_deg, range_noise_m, ...); not the station pose"}
        stations:
          type: array
          minItems: 1
          items:
            oneOf:
              - {type: object, required: [x, y, z], additionalProperties: false, properties: {x: {type: number}, y: {type: number}, z: {type: number}, heading_deg: {type: number}}}
              - {type: array, items: {type: number}, minItems: 3, maxItems: 4}
        processing: {type: array, items: {type: string}, description: "tunnel, traces"}
        tunnel: {type: object, required: [design], additionalProperties: false, properties: {design: {type: string, description: "Tunnel design file; relative: to the instrument profile's folder"}}}
        time_scale: {type: number}
        resume: {type: boolean}
paths:
  /healthz:
    get:
      summary: Liveness and the instrument (no token needed)
      security: []
      responses:
        "200": {description: OK, content: {application/json: {schema: {type: object}}}}
  /metrics:
    get:
      summary: Prometheus text metrics
      responses:
        "200": {description: OK, content: {text/plain: {schema: {type: string}}}}
        "401": {$ref: "#/components/responses/Error"}
  /api/v1:
    get:
      summary: API index (every route)
      responses:
        "200": {description: OK, content: {application/json: {schema: {type: object}}}}
  /api/v1/devices:
    get:
      summary: Devices of the instrument with their properties
      responses:
        "200": {description: OK, content: {application/json: {schema: {type: object, properties: {instrument: {type: string}, devices: {type: array, items: {$ref: "#/components/schemas/Device"}}}}}}}
  /api/v1/devices/{device}:
    parameters: [{$ref: "#/components/parameters/device"}]
    get:
      summary: One device
      responses:
        "200": {description: OK, content: {application/json: {schema: {$ref: "#/components/schemas/Device"}}}}
        "404": {$ref: "#/components/responses/Error"}
  /api/v1/devices/{device}/properties/{property}:
    parameters: [{$ref: "#/components/parameters/device"}, {$ref: "#/components/parameters/property"}]
    get:
      summary: One property with its value, unit and allowed values or limits
      responses:
        "200": {description: OK, content: {application/json: {schema: {$ref: "#/components/schemas/Property"}}}}
        "404": {$ref: "#/components/responses/Error"}
    put:
      summary: Set a property; validated by the property model
      requestBody:
        required: true
        content:
          application/json:
            schema: {type: object, required: [value], additionalProperties: false, properties: {value: {}}}
      responses:
        "200": {description: The property after the write, content: {application/json: {schema: {$ref: "#/components/schemas/Property"}}}}
        "400": {description: "Invalid value; the error lists allowed values or limits", content: {application/json: {schema: {$ref: "#/components/schemas/Error"}}}}
        "404": {$ref: "#/components/responses/Error"}
        "409": {description: "Read-only, before-initialisation only, or the device is locked by a run (busy)", content: {application/json: {schema: {$ref: "#/components/schemas/Error"}}}}
  /api/v1/steps:
    get:
      summary: Processing steps a plan may name
      responses:
        "200": {description: OK, content: {application/json: {schema: {type: object}}}}
  /api/v1/queue:
    get:
      summary: The run queue (held after a failure when the profile says stop_on_failure)
      responses:
        "200": {description: OK, content: {application/json: {schema: {type: object, properties: {held: {type: boolean}, reason: {type: string, nullable: true}, queued: {type: integer}, active: {type: string, nullable: true}, stop_on_failure: {type: boolean}}}}}}
  /api/v1/queue/resume:
    post:
      summary: Release a held queue
      responses:
        "200": {description: OK, content: {application/json: {schema: {type: object}}}}
  /api/v1/audit:
    get:
      summary: "The audit log (role admin): every change made through the API with the token's name, oldest first"
      parameters:
        - {name: after, in: query, required: false, schema: {type: integer, minimum: 0}}
        - {name: limit, in: query, required: false, schema: {type: integer, minimum: 1, maximum: 10000, default: 1000}}
      responses:
        "200": {description: "{entries: [{id, time, actor, action, target, old, new, status}]}"}
        "403": {description: the token's role is not admin}
  /api/v1/retention:
    get:
      summary: "The retention policy's dry run (role admin): the finished runs it would delete and why, and the unfetched ones it keeps"
      responses:
        "200": {description: "{applied: false, delete: [{run_id, ended, bytes, fetched, why}], kept_unfetched: [...], finished_bytes}"}
        "400": {description: no retention policy is configured}
  /api/v1/retention/apply:
    post:
      summary: Apply the retention policy (role admin); the run records stay, marked deleted
      responses:
        "200": {description: "{applied: true, delete: [...], kept_unfetched: [...], finished_bytes}"}
  /api/v1/runs/{id}/archive:
    post:
      summary: "Move a finished run's folder to retention.archive_to (role admin); its files are then served from there"
      parameters:
        - {name: id, in: path, required: true, schema: {type: string}}
      responses:
        "200": {description: "{run_id, archived_to}"}
        "409": {description: the run has not finished, or was archived or deleted already}
  /api/v1/runs:
    get:
      summary: Runs in submission order
      parameters:
        - {name: state, in: query, required: false, schema: {type: string, enum: [queued, running, paused, done, failed, aborted, interrupted]}}
      responses:
        "200": {description: OK, content: {application/json: {schema: {type: object, properties: {runs: {type: array, items: {type: object}}}}}}}
    post:
      summary: Submit a plan; it is validated against the instrument and queued
      requestBody:
        required: true
        content:
          application/json: {schema: {$ref: "#/components/schemas/Plan"}}
          application/yaml: {schema: {$ref: "#/components/schemas/Plan"}}
      responses:
        "201": {description: Queued, headers: {Location: {schema: {type: string}}}, content: {application/json: {schema: {$ref: "#/components/schemas/Run"}}}}
        "400": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
  /api/v1/runs/{id}:
    parameters: [{$ref: "#/components/parameters/id"}]
    get:
      summary: One run
      responses:
        "200": {description: OK, content: {application/json: {schema: {$ref: "#/components/schemas/Run"}}}}
        "404": {$ref: "#/components/responses/Error"}
  /api/v1/runs/{id}/abort:
    parameters: [{$ref: "#/components/parameters/id"}]
    post:
      summary: Abort after the slice in progress (stored slices stay); a queued run never starts
      responses:
        "200": {description: OK, content: {application/json: {schema: {$ref: "#/components/schemas/Run"}}}}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
  /api/v1/runs/{id}/pause:
    parameters: [{$ref: "#/components/parameters/id"}]
    post:
      summary: Pause a running run between slices, or after the sector in progress (a laser scan sweeps that station again on resume)
      responses:
        "200": {description: OK, content: {application/json: {schema: {$ref: "#/components/schemas/Run"}}}}
        "409": {$ref: "#/components/responses/Error"}
  /api/v1/runs/{id}/resume:
    parameters: [{$ref: "#/components/parameters/id"}]
    post:
      summary: Resume a paused run
      responses:
        "200": {description: OK, content: {application/json: {schema: {$ref: "#/components/schemas/Run"}}}}
        "409": {$ref: "#/components/responses/Error"}
  /api/v1/runs/{id}/process:
    parameters: [{$ref: "#/components/parameters/id"}]
    post:
      summary: Run processing steps again on an ended run, from its stored slices or sectors (202; results in the run's `reprocessing`)
      requestBody:
        required: false
        content:
          application/json:
            schema:
              type: object
              additionalProperties: false
              properties:
                steps: {type: array, description: "Steps as a plan writes them (a name, or {name: {key: value}}); default: the plan's", items: {}}
      responses:
        "202": {description: Started, content: {application/json: {schema: {type: object}}}}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
  /api/v1/runs/{id}/events:
    parameters:
      - {$ref: "#/components/parameters/id"}
      - {name: Last-Event-ID, in: header, required: false, schema: {type: integer}, description: "Resume after this event"}
      - {name: from, in: query, required: false, schema: {type: integer}, description: "First event id to send (default 1)"}
    get:
      summary: The run's documents as Server-Sent Events; the stream ends when the run is final
      responses:
        "200": {description: "text/event-stream: id (stream sequence), event (state, start, descriptor, event, progress, result, stop), data ({kind, seq, doc})", content: {text/event-stream: {schema: {type: string}}}}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /api/v1/runs/{id}/journal:
    parameters: [{$ref: "#/components/parameters/id"}]
    get:
      summary: "The journal: one row per durable slice ({slices: [...]}) or, for a laser scan, per durable sector ({sectors: [{index, station, sector, points, file, stored_at, recovered}]})"
      responses:
        "200": {description: OK, content: {application/json: {schema: {type: object}}}}
  /api/v1/runs/{id}/files:
    parameters: [{$ref: "#/components/parameters/id"}]
    get:
      summary: Files of the run folder (symbolic links are never listed)
      responses:
        "200": {description: OK, content: {application/json: {schema: {type: object}}}}
  /api/v1/runs/{id}/files/{path}:
    parameters:
      - {$ref: "#/components/parameters/id"}
      - {name: path, in: path, required: true, schema: {type: string}, description: "Path inside the run folder (may contain /; never .. or an absolute path)"}
    get:
      summary: Download a file of the run folder
      responses:
        "200": {description: The file, content: {application/octet-stream: {schema: {type: string, format: binary}}}}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
  /api/v1/runs/{id}/preview:
    parameters:
      - {$ref: "#/components/parameters/id"}
    get:
      summary: "The newest preview of the growing model of a z-stack with reconstruct (results/reconstruct/preview.bin, docs/file-formats.md); ETag \"preview-GENERATION\", 304 on If-None-Match; headers X-Preview-Generation, X-Preview-Final"
      parameters:
        - {name: If-None-Match, in: header, required: false, schema: {type: string}}
      responses:
        "200": {description: preview.bin, content: {application/octet-stream: {schema: {type: string, format: binary}}}}
        "304": {description: The generation named by If-None-Match is still the newest}
        "404": {$ref: "#/components/responses/Error"}
  /api/v1/live.png:
    get:
      summary: "The newest stored slice as PNG (newest-wins); during a laser scan the newest sector seen from above, or (channel=deviation) the tunnel step's live deviation map"
      parameters:
        - {name: channel, in: query, required: false, schema: {type: string}, description: "A channel of the z-stack; laser scans: plan (default) or deviation"}
      responses:
        "200": {description: PNG, content: {image/png: {schema: {type: string, format: binary}}}}
        "404": {$ref: "#/components/responses/Error"}
  /api/v1/live:
    get:
      summary: "Live mode's state: on, channels, the newest frame id, frames acquired/shown/dropped, the last scan error"
      responses:
        "200": {description: "{on, generation, available_channels, channels, frame_id, counters: {acquired, shown, dropped, errors}, last_error, runs_waiting}"}
    post:
      summary: "Live mode on or off: {on: true|false, channel?: NAME, channels?: [NAME]}; 409 while a run holds the devices"
      requestBody:
        content:
          application/json:
            schema:
              type: object
              required: [on]
              additionalProperties: false
              properties:
                on: {type: boolean}
                channel: {type: string}
                channels: {type: array, items: {type: string}}
      responses:
        "200": {description: "The live state (as GET)"}
        "400": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
  /api/v1/live/events:
    get:
      summary: "Live frames as Server-Sent Events: `live` (the state, first and on every change) and `frame` ({generation, id, acquired_unix_us, z_um, channels: [{name, width, height, bits, min, max, mean, full_scale, saturated, saturated_fraction, histogram}], counters})"
      responses:
        "200": {description: "text/event-stream", content: {text/event-stream: {schema: {type: string}}}}
        "503": {$ref: "#/components/responses/Error"}
  /api/v1/live/frame.grey:
    get:
      summary: "The newest live frame as 8-bit grey (row-major, one byte a pixel; frame.png's contrast stretch, its percentiles from one pixel of each block), reduced by the integer bin that keeps its larger side at least `max` (each pixel the mean of its block); header X-Frame: {id, channel, width, height (as served), frame_width, frame_height, bin, z_um, acquired_unix_us}, X-Frame-Id; counts it as shown"
      parameters:
        - {name: channel, in: query, required: false, schema: {type: string}, description: "A live channel (default: the first)"}
        - {name: max, in: query, required: false, schema: {type: integer, minimum: 0, maximum: 65536}, description: "The served larger side at least this (0 or none: full resolution)"}
      responses:
        "200": {description: pixels, content: {application/octet-stream: {schema: {type: string, format: binary}}}}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
  /api/v1/live/frame.png:
    get:
      summary: "The newest live frame as an 8-bit PNG (header X-Frame-Id: its id); counts it as shown"
      parameters:
        - {name: channel, in: query, required: false, schema: {type: string}, description: "A live channel (default: the first)"}
      responses:
        "200": {description: PNG, content: {image/png: {schema: {type: string, format: binary}}}}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
  /api/v1/live/frame.raw:
    get:
      summary: "The newest live frame's pixels as the detector gave them (uint8 or little-endian uint16, row-major); header X-Frame: {id, channel, width, height, dtype, bits, z_um, acquired_unix_us} as JSON; counts it as shown"
      parameters:
        - {name: channel, in: query, required: false, schema: {type: string}, description: "A live channel (default: the first)"}
      responses:
        "200": {description: pixels, content: {application/octet-stream: {schema: {type: string, format: binary}}}}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
  /api/v1/stop:
    post:
      summary: "Stop-all: live mode off, the active run aborted, the queue held (POST /api/v1/queue/resume releases it), every device in its safe state before the answer (docs/safety.md)"
      responses:
        "200": {description: "{stopped: [what was done], aborted_run, safe_state: [{device, action, settings, ok, error}], queue}"}
  /api/v1/session:
    get:
      summary: "Whether this client is authenticated (bearer token or console session cookie); needs no token"
      security: []
      responses:
        "200": {description: "{token_required, authenticated, caller: {name, role}}"}
    post:
      summary: "Log in with the daemon's token ({token}): sets the cookie lithoscan_session (HttpOnly, SameSite=Strict, 12 h)"
      security: []
      responses:
        "200": {description: "{token_required, authenticated: true}"}
        "401": {$ref: "#/components/responses/Error"}
  /api/v1/session/end:
    post:
      summary: "Log out: the session is revoked and its cookie cleared"
      responses:
        "200": {description: "{token_required, authenticated: false}"}
  /:
    get:
      summary: "The operator console (docs/console.md); needs no token: it shows a login prompt"
      security: []
      responses:
        "200": {description: "HTML, with a Content-Security-Policy header", content: {text/html: {schema: {type: string}}}}
  /console/{path}:
    get:
      summary: "The console's files (scripts, styles), embedded in lithoscand at build time"
      security: []
      parameters:
        - {name: path, in: path, required: true, schema: {type: string}}
      responses:
        "200": {description: "The file"}
        "404": {$ref: "#/components/responses/Error"}
