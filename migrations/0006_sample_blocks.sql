-- A stopped session's fused samples packed in blocks of up to 512 per target (the same values as
-- its `samples` rows, which stay), so exports read a few hundred rows instead of one per sample.
-- Written with the final (smoothed) samples; deleted whenever sample rows of the session are
-- written. Layout: server/aggregator/src/sample_blocks.rs.
CREATE TABLE sample_blocks (
    session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    target TEXT NOT NULL,
    first_t_ns INTEGER NOT NULL,
    count INTEGER NOT NULL,
    data BLOB NOT NULL,
    PRIMARY KEY (session_id, target, first_t_ns)
) WITHOUT ROWID;
