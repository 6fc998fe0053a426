-- Job leases: the replica running a queued or running job holds its row's lease and renews
-- it; a replica starting up takes over (and closes) only jobs whose lease has run out.
ALTER TABLE jobs ADD COLUMN owner text, ADD COLUMN lease_until timestamptz;
