//! `finstab-server`: serves finstab worlds over dm_env_rpc (gRPC). Prints
//! `listening on HOST:PORT` as its first line, then serves until Ctrl-C or SIGTERM.

use std::process::ExitCode;

use finstab_server::ServerConfig;

fn main() -> ExitCode {
    // One flag per field of `ServerConfig`, made from its declaration (help, default, range).
    let matches = ServerConfig::command().get_matches();
    let cfg = match ServerConfig::from_matches(&matches) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("finstab-server: {e}");
            return ExitCode::from(2);
        }
    };
    let mut server = match finstab_server::start(cfg) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("finstab-server: {e}");
            return ExitCode::from(2);
        }
    };
    println!("listening on {}", server.local_addr);
    let signals = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build();
    let Ok(rt) = signals else {
        eprintln!("finstab-server: cannot wait for signals");
        return ExitCode::FAILURE;
    };
    rt.block_on(async {
        let ctrl_c = tokio::signal::ctrl_c();
        #[cfg(unix)]
        {
            let mut term =
                match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                    Ok(t) => t,
                    Err(_) => return ctrl_c.await.unwrap_or(()),
                };
            tokio::select! {
                _ = ctrl_c => {},
                _ = term.recv() => {},
            }
        }
        #[cfg(not(unix))]
        let _ = ctrl_c.await;
    });
    match server.shutdown() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("finstab-server: {e}");
            ExitCode::FAILURE
        }
    }
}
