"""Physics in plain numpy: size distributions and their bins (sizes), percolation laws S(a_i,
a_j) (percolation), the velocity fields of the chute, heap and cone (kinematics), and the
checked mixture every solver takes (mixture).
"""
