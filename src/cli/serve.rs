pub fn run(_a: ServeArgs) -> anyhow::Result<()> { Ok(()) } #[derive(clap::Args)] pub struct ServeArgs {}
