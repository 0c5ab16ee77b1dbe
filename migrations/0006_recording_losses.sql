-- What each MCAP file holds and what was lost in its time (the recorder's queue full, a write
-- that failed): the run's record counts every loss. Files closed before, or repaired, have NULL.
ALTER TABLE recordings ADD COLUMN messages INTEGER;
ALTER TABLE recordings ADD COLUMN lost_messages INTEGER;
