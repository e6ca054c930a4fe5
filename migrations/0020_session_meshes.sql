-- The part's mesh attached to a session (issue 18): the file as uploaded (STL, PLY or OBJ, metres,
-- the session's frame), one per session, gone with its session.
CREATE TABLE session_meshes (
    session_id INTEGER PRIMARY KEY NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    -- stl, ply or obj
    format TEXT NOT NULL,
    data BLOB NOT NULL,
    vertices INTEGER NOT NULL,
    triangles INTEGER NOT NULL,
    uploaded_ns INTEGER NOT NULL
);
