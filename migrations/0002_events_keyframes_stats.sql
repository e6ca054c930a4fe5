-- Issue #6: where an event came from, cloud keyframes, and cached session statistics.
-- Times are integer nanoseconds since the Unix epoch in the aggregator's clock.

-- `api` for events posted to POST /api/sessions/{id}/events, `trigger` for spray events derived
-- from the trigger marker (re-derived, so replaced, whenever a session is fused again).
ALTER TABLE events ADD COLUMN source TEXT NOT NULL DEFAULT 'api';
CREATE INDEX events_session ON events(session_id, t_ns);

-- About one cloud per second per camera while recording, kept in the camera frame (as sent:
-- `points` is `count` times i16 x, y, z in quanta of `quantum_m` metres, then u8 r, g, b, little-
-- endian, 9 bytes a point) with the booth_from_camera pose in use when it arrived (row-major 4x4
-- JSON, NULL when the camera had none), so a better calibration can place it again.
CREATE TABLE cloud_keyframes (
    session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    node TEXT NOT NULL,
    t_ns INTEGER NOT NULL,
    t_capture_ns INTEGER NOT NULL,
    quantum_m REAL NOT NULL,
    count INTEGER NOT NULL,
    points BLOB NOT NULL,
    booth_from_camera TEXT,
    PRIMARY KEY (session_id, node, t_ns)
) WITHOUT ROWID;

-- The statistics of a session's final fused path (JSON), computed on first read after the
-- session stopped; cleared whenever its samples are replaced.
ALTER TABLE sessions ADD COLUMN stats TEXT;
