-- boothcap's first schema: sessions, raw per-camera frames and observations, fused samples,
-- events, calibrations, and each node's durable sequence number.
-- Times are integer nanoseconds since the Unix epoch in the aggregator's clock.

CREATE TABLE calibrations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    created_at_ns INTEGER NOT NULL,
    kind TEXT NOT NULL,
    -- JSON: {"cameras": {"<node>": [[4x4 row-major booth_from_camera]]}, ...}
    body TEXT NOT NULL,
    active INTEGER NOT NULL DEFAULT 0
);

CREATE TABLE sessions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    operator TEXT,
    part TEXT,
    notes TEXT,
    status TEXT NOT NULL CHECK (status IN ('recording', 'stopped', 'interrupted')),
    started_at_ns INTEGER NOT NULL,
    stopped_at_ns INTEGER,
    calibration_id INTEGER REFERENCES calibrations(id),
    -- JSON of the booth_from_camera poses the session was fused with.
    calibration TEXT
);

-- One row per marker batch (camera frame) a node sent during a recording, with or without markers.
CREATE TABLE frames (
    session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    node TEXT NOT NULL,
    seq INTEGER NOT NULL,
    t_capture_ns INTEGER NOT NULL,
    t_ns INTEGER NOT NULL,
    markers INTEGER NOT NULL,
    PRIMARY KEY (session_id, node, seq)
) WITHOUT ROWID;

-- Raw marker observations in the camera frame, kept so a session can be fused again.
CREATE TABLE observations (
    session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    node TEXT NOT NULL,
    seq INTEGER NOT NULL,
    idx INTEGER NOT NULL,
    marker TEXT NOT NULL,
    flags INTEGER NOT NULL,
    u_px REAL NOT NULL,
    v_px REAL NOT NULL,
    area_px INTEGER NOT NULL,
    x_m REAL,
    y_m REAL,
    z_m REAL,
    sx_m REAL,
    sy_m REAL,
    sz_m REAL,
    PRIMARY KEY (session_id, node, seq, idx)
) WITHOUT ROWID;

-- Fused samples in the booth frame.
CREATE TABLE samples (
    session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    target TEXT NOT NULL,
    t_ns INTEGER NOT NULL,
    x_m REAL NOT NULL,
    y_m REAL NOT NULL,
    z_m REAL NOT NULL,
    qw REAL,
    qx REAL,
    qy REAL,
    qz REAL,
    speed_mps REAL NOT NULL,
    views TEXT NOT NULL,
    residual_m REAL NOT NULL,
    predicted INTEGER NOT NULL,
    PRIMARY KEY (session_id, target, t_ns)
) WITHOUT ROWID;

CREATE TABLE events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    t_ns INTEGER NOT NULL,
    kind TEXT NOT NULL
);

-- The highest marker-batch sequence number of each node that is durable.
CREATE TABLE node_seqs (
    node TEXT PRIMARY KEY,
    durable_seq INTEGER NOT NULL
);

-- At most one recording at a time, enforced by the database itself.
CREATE UNIQUE INDEX one_recording ON sessions(status) WHERE status = 'recording';
CREATE INDEX sessions_started ON sessions(started_at_ns);
