"""Settings: defaults of the contract and DRIFT_ environment variables."""

from __future__ import annotations

from service.platform.settings import Settings, get_settings


def test_defaults(monkeypatch):
    for name in ("DRIFT_DATABASE_URL", "DRIFT_ADMIN_TOKEN", "DRIFT_PORT"):
        monkeypatch.delenv(name, raising=False)
    s = Settings()
    assert s.database_url == "sqlite:///./drift.db"
    assert s.admin_token is None
    assert (s.host, s.port) == ("127.0.0.1", 8000)
    assert s.max_body_bytes == 64 * 1024 * 1024
    assert s.max_samples_per_run == 20_000_000
    assert s.max_ws_frame_bytes == 1024 * 1024
    assert s.in_process_worker is None and s.use_in_process_worker is True
    assert s.cors_origins == []


def test_environment(monkeypatch):
    monkeypatch.setenv("DRIFT_DATABASE_URL", "postgresql+psycopg://u@h:5432/d")
    monkeypatch.setenv("DRIFT_ADMIN_TOKEN", "secret")
    monkeypatch.setenv("DRIFT_PORT", "9000")
    monkeypatch.setenv("DRIFT_CORS_ORIGINS", '["http://a.example"]')
    s = Settings()
    assert s.port == 9000 and s.cors_origins == ["http://a.example"]
    assert s.admin_token.get_secret_value() == "secret"
    assert "secret" not in repr(s)  # SecretStr: never printed
    assert s.use_in_process_worker is False  # PostgreSQL: separate workers
    assert Settings(in_process_worker=True).use_in_process_worker is True


def test_get_settings_cached(monkeypatch):
    get_settings.cache_clear()
    try:
        assert get_settings() is get_settings()
    finally:
        get_settings.cache_clear()


def test_processes(monkeypatch):
    import pytest
    from pydantic import ValidationError

    monkeypatch.delenv("DRIFT_PROCESSES", raising=False)
    assert Settings().processes == 1
    monkeypatch.setenv("DRIFT_PROCESSES", "3")
    assert Settings().processes == 3
    monkeypatch.setenv("DRIFT_PROCESSES", "0")
    with pytest.raises(ValidationError, match="processes"):
        Settings()
