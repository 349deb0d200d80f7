//! `partpose bench` (being written; see issue 2).

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`partpose bench` is not built yet")
}
