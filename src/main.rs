//! The `armcal` binary: parses the command line and dispatches to `cli`.

mod cli;

fn main() -> std::process::ExitCode {
    // A closed pipe (`armcal ... | head`) ends output quietly instead of panicking.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .unwrap_or("");
        if msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default_hook(info);
    }));
    cli::run()
}
