-- PostgreSQL's form of ../0004: a run the station stopped cleanly is `stopped`.
ALTER TABLE runs DROP CONSTRAINT runs_state_check;
ALTER TABLE runs ADD CONSTRAINT runs_state_check
    CHECK (state IN ('running', 'paused', 'aborted', 'completed', 'interrupted', 'stopped'));
