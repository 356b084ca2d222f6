//! OpenDiHu fiber `.bin` files (reference §1). (API skeleton: the implementation is being written.)
