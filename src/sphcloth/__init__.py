"""sphcloth: SPH fluid two-way coupled with cloth (Harada, Koshizuka, Kawaguchi 2007), in NVIDIA Warp."""
