//! `ecat-drive-sim`: one EtherCAT CiA 402 SubDevice on a raw socket (to be written).

fn main() {
    eprintln!("ecat-drive-sim: not built yet");
    std::process::exit(1);
}
