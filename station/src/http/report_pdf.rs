//! A run's report as PDF (`GET /runs/{id}/report.pdf`), printed by headless Chromium from the
//! report page itself (`/report.html`), so the PDF is what the page shows and prints: one
//! layout, A4 by its print style sheet. Chromium is Debian's `chromium` (or `STATION_CHROMIUM`);
//! without it the answer is 503 `not_installed`, naming it. The page is opened on this
//! station's own address with a viewer token that lives for the print only.

use super::answer::{Fails, INPUT, INTERNAL, NOT_FOUND, PdfFile, STORE, VIEWER};
use super::auth::{Caller, Role};
use super::error::ApiPath;
use super::{ApiError, AppState, internal, store};
use crate::ids::RunId;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use std::path::PathBuf;
use std::time::Duration;

/// How long a print may take before it is given up.
const PRINT_LIMIT: Duration = Duration::from_secs(60);

/// The Chromium to print with: `STATION_CHROMIUM`, or the first of the usual names on the PATH.
fn chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("STATION_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|d| ["chromium", "chromium-browser", "google-chrome"].map(|n| d.join(n)))
        .find(|f| f.is_file())
}

/// Print the report page of run `id` to a PDF's bytes.
async fn print(st: &AppState, id: RunId, who: &Caller) -> Result<Vec<u8>, ApiError> {
    let exe = chromium().ok_or_else(|| {
        ApiError::NotInstalled(
            "the PDF report is printed by headless Chromium, which is not installed here (Debian: apt install chromium; \
             or set STATION_CHROMIUM); /report.html prints from any browser"
                .into(),
        )
    })?;
    let token = st.tokens.grant_viewer(&format!("report printer for {}", who.name), PRINT_LIMIT)?;
    let mut addr = st.http_addr;
    if addr.ip().is_unspecified() {
        addr.set_ip(std::net::Ipv4Addr::LOCALHOST.into());
    }
    let dir = tempfile::tempdir().map_err(internal)?;
    let out = dir.path().join("report.pdf");
    let url = format!("http://{addr}/report.html?run={id}&print=1#token={token}");
    let mut cmd = tokio::process::Command::new(&exe);
    cmd.args([
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--no-pdf-header-footer",
        "--run-all-compositor-stages-before-draw",
        // The page draws once its requests are answered: virtual time waits for them.
        "--virtual-time-budget=20000",
    ])
    .arg(format!("--user-data-dir={}", dir.path().join("profile").display()))
    .arg(format!("--print-to-pdf={}", out.display()))
    .arg(url)
    .stdin(std::process::Stdio::null())
    .stdout(std::process::Stdio::null())
    .stderr(std::process::Stdio::piped())
    .kill_on_drop(true);
    let child =
        cmd.spawn().map_err(|e| ApiError::NotInstalled(format!("{} did not start: {e}", exe.display())))?;
    let done = tokio::time::timeout(PRINT_LIMIT, child.wait_with_output())
        .await
        .map_err(|_| ApiError::Internal(format!("Chromium did not print the report within {PRINT_LIMIT:?}")))?
        .map_err(internal)?;
    let pdf = tokio::fs::read(&out).await.unwrap_or_default();
    if !done.status.success() || !pdf.starts_with(b"%PDF") {
        let said = String::from_utf8_lossy(&done.stderr);
        let last = said.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("no output");
        return Err(ApiError::Internal(format!(
            "Chromium did not print the report ({}): {last}",
            done.status
        )));
    }
    Ok(pdf)
}

/// A run's report as PDF, printed by headless Chromium from `/report.html` (A4).
#[utoipa::path(get, path = "/runs/{id}/report.pdf", tag = "runs", params(("id" = i64, Path)))]
pub(super) async fn report_pdf(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<RunId>,
) -> Result<PdfFile, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE | INTERNAL }>> {
    who.require(Role::Viewer)?;
    store(&st)?.run(id).await.map_err(internal)?.ok_or(ApiError::NotFound { what: format!("run {id}") })?;
    let pdf = print(&st, id, &who).await?;
    Ok(PdfFile(
        (
            [
                (header::CONTENT_TYPE, "application/pdf".to_owned()),
                (header::CONTENT_DISPOSITION, format!("attachment; filename=\"run-{id}-report.pdf\"")),
            ],
            pdf,
        )
            .into_response(),
    ))
}

/// `GET /runs/{id}/report.pdf`.
pub(super) fn router() -> utoipa_axum::router::OpenApiRouter<AppState> {
    utoipa_axum::router::OpenApiRouter::new().routes(utoipa_axum::routes!(report_pdf))
}
