-- One table per collection of the store; a row is one record: its name (the file stem of the
-- data directory), the payload version it was written with, and the payload. Type json keeps
-- the text exactly as written (every digit of every float), unlike jsonb.
CREATE TABLE cases (
    name text PRIMARY KEY,
    version integer NOT NULL CHECK (version > 0),
    payload json NOT NULL,
    written_at timestamptz NOT NULL DEFAULT now()
);
CREATE TABLE classifiers (LIKE cases INCLUDING ALL);
CREATE TABLE jobs (LIKE cases INCLUDING ALL);
-- the active classifier of each case: one record named 'active', as active.json
CREATE TABLE active (LIKE cases INCLUDING ALL);
