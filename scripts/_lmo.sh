# Sourced by the data scripts: the generator and the 8 LM-O meshes of ../shared/data with their ids.
GEN=${GEN:-.venv/bin/gen}
LMO=../shared/data/lmo/models
M=("$LMO"/obj_0000{01,05,06,08,09,10,11,12}.ply)
IDS=(1 5 6 8 9 10 11 12)
