-- Every change of a record is announced on channel afdi_changes as
-- '<table>/<INSERT|UPDATE|DELETE>/<name>', so that every replica re-reads what another one
-- wrote (notifications are sent at commit, in commit order).
CREATE FUNCTION afdi_notify_change() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    PERFORM pg_notify('afdi_changes', TG_TABLE_NAME || '/' || TG_OP || '/' ||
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
