MODULE kr360_cell
    ! hand-written: a spot pattern on the table
    PERS tooldata tSpot:=[TRUE,[[450,0,0],[1,0,0,0]],[200,[250,0,0],[1,0,0,0],0,0,0]];
    TASK PERS wobjdata wTable:=[FALSE,TRUE,"",[[500,0,100],[1,0,0,0]],[[0,300,0],[0.996194698,0,0,-0.087155743]]];
    CONST jointtarget jHome:=[[90.00,30.00,20.00,0.00,-60.00,0.00],[2000.00,9E+09,9E+09,9E+09,9E+09,9E+09]];
    CONST robtarget p10:=[[1949.49,2851.37,1221.46],[0.535770,0.066642,-0.038862,0.840833],[0,-1,0,0],[3402.79,9E+09,9E+09,9E+09,9E+09,9E+09]];
    CONST robtarget p20:=[[2555.58,2768.68,828.31],[0.386954,-0.026103,-0.047992,0.920479],[0,-1,0,0],[3069.35,9E+09,9E+09,9E+09,9E+09,9E+09]];
    PERS robtarget p30:=[[821.55,2855.06,1756.75],[0.714791,-0.067921,0.092586,0.689846],
        [0,-1,0,0],[1617.29,9E+09,9E+09,9E+09,9E+09,9E+09]];
    VAR robtarget p40:=[[1726.08,1901.58,1277.83],[0.508127,-0.228587,0.016015,0.830240],[0,-1,0,0],[2069.18,9E+09,9E+09,9E+09,9E+09,9E+09]];
    PROC main()
        MoveAbsJ jHome\NoEOffs, v1000, z50, tSpot;
        MoveJ p10, v1000, z50, tSpot\WObj:=wTable; ! first spot
        MoveL [[572.67,1689.83,1036.72],[0.750908,-0.177134,0.095805,0.628953],[0,-1,0,0],[1157.15,9E+09,9E+09,9E+09,9E+09,9E+09]], v200, fine, tSpot\WObj:=wTable;
        MoveL \Conc, p20, v200\T:=2, z10, tSpot\WObj:=wTable;
        MoveC p30, p40, v100, z10, tSpot\WObj:=wTable;
        ! MoveL p10, v100, fine, tSpot;  (commented out: not a target)
        TPWrite "MoveL p99 in a string is not a motion";
        MoveAbsJ jHome\NoEOffs, v1000, z50, tSpot;
    ENDPROC
ENDMODULE
