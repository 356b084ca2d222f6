//! VTK XML writers for ParaView. (API skeleton: the implementation is being written.)
