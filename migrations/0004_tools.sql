-- Rigid bodies (tools): markers in the tool's own frame and the TCP, as the REST contract's
-- tool objects hold them. Defined by hand, from fused positions, by a pivot calibration or
-- from the aggregator's --tool flags.
CREATE TABLE tools (
    name TEXT PRIMARY KEY,
    -- JSON: [{"marker": "blue", "tool_m": [x, y, z]}, ...]
    markers TEXT NOT NULL,
    -- JSON: [x, y, z], metres in the tool frame
    tcp_tool_m TEXT NOT NULL,
    pivot_rms_m REAL,
    updated_at_ns INTEGER NOT NULL
);
