-- Every change of a record is announced on channel afdi_changes as '<table>/<name>', so that
-- every replica re-reads what another one wrote (the notification is sent at commit).
CREATE FUNCTION afdi_notify_change() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    PERFORM pg_notify('afdi_changes', TG_TABLE_NAME || '/' ||
        CASE TG_OP WHEN 'DELETE' THEN OLD.name ELSE NEW.name END);
    RETURN NULL;
END
$$;
CREATE TRIGGER cases_changed AFTER INSERT OR UPDATE OR DELETE ON cases
    FOR EACH ROW EXECUTE FUNCTION afdi_notify_change();
CREATE TRIGGER classifiers_changed AFTER INSERT OR UPDATE OR DELETE ON classifiers
    FOR EACH ROW EXECUTE FUNCTION afdi_notify_change();
CREATE TRIGGER jobs_changed AFTER INSERT OR UPDATE OR DELETE ON jobs
    FOR EACH ROW EXECUTE FUNCTION afdi_notify_change();
CREATE TRIGGER active_changed AFTER INSERT OR UPDATE OR DELETE ON active
    FOR EACH ROW EXECUTE FUNCTION afdi_notify_change();
