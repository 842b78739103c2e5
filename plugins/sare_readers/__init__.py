"""Dataset readers: Breaking Bad folders, RPF and GARF HDF5 files, a plain folder of pieces."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register("reader", "breaking_bad", "sare_readers.breaking_bad:BreakingBadReader", "Breaking Bad folders: data_split/*.txt + fractured_*/piece_*.obj|ply")
    register("reader", "rpf_hdf5", "sare_readers.hdf5:RPFHDF5Reader", "RPF HDF5: data_split/<ds>/<split>, <key>/<part>/{vertices,faces,normals}")
    register("reader", "garf_hdf5", "sare_readers.hdf5:GARFHDF5Reader", "GARF HDF5: <key>/pieces/<k>/{vertices,faces,shared_faces}")
    register("reader", "folder", "sare_readers.folder:FolderReader", "one instance from a folder of PLY/OBJ/STL pieces (meshes or point clouds)")
