-- PostgreSQL's form of ../0006.
ALTER TABLE recordings ADD COLUMN messages BIGINT;
ALTER TABLE recordings ADD COLUMN lost_messages BIGINT;
