-- Named API tokens with roles (issue 16): only the SHA-256 of each secret is stored; a revoked
-- token keeps its row (and its name) so the audit log's names stay meaningful.
CREATE TABLE tokens (
    name TEXT PRIMARY KEY NOT NULL,
    -- viewer, operator, admin or node
    role TEXT NOT NULL,
    -- node tokens: JSON array of the node names the token may ingest as; NULL otherwise
    nodes TEXT,
    -- hex SHA-256 of the secret
    secret_sha256 TEXT NOT NULL UNIQUE,
    created_ns INTEGER NOT NULL,
    last_used_ns INTEGER,
    revoked_ns INTEGER
);

-- Who did what and when: one row per state-changing request (refused ones too) and per failed
-- login.
CREATE TABLE audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    t_ns INTEGER NOT NULL,
    -- the token's name ("admin" for --token, "anonymous" without any token)
    actor TEXT NOT NULL,
    role TEXT NOT NULL,
    -- e.g. "POST /api/sessions/3/stop"
    action TEXT NOT NULL,
    status INTEGER NOT NULL,
    peer TEXT NOT NULL
);
CREATE INDEX audit_t ON audit (t_ns);
