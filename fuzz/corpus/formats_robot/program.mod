MODULE Boothcap
  ! 2 strokes, 6 targets; positions in mm in work object wBooth, TCP of tool tSprayGun (z along the spray axis).
  ! Paint: doPaint switched 100 ms before each demonstrated trigger edge, while moving.
  ! Expected on the controller: digital output doPaint (1 opens the gun).
  PERS tooldata tSprayGun := [TRUE,[[0,0,0],[1,0,0,0]],[1,[0,0,50],[1,0,0,0],0,0,0]];
  TASK PERS wobjdata wBooth := [FALSE,TRUE,"",[[0,0,0],[1,0,0,0]],[[0,0,0],[1,0,0,0]]];
  CONST speeddata vB250 := [250,500,5000,1000];
  CONST speeddata vB320 := [320,500,5000,1000];
  CONST zonedata zPath := [FALSE,5,7.5,7.5,0.75,7.5,0.75];
  CONST zonedata zAir := [FALSE,20,30,30,3,30,3];
  CONST jointtarget jHome := [[0,-89.9544,89.9544,-89.9544,-89.9544,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];
  VAR triggdata trPaintOn;
  VAR triggdata trPaintOff;
  CONST robtarget a1 := [[600,-200,400],[0,1,0,0],[0,-2,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];
  CONST robtarget p1_1 := [[600,-200,300],[0,1,0,0],[0,-2,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];
  CONST robtarget p1_2 := [[600,-120,300],[0,1,0,0],[0,-2,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];
  CONST robtarget p1_3 := [[600,-40,300],[0,1,0,0],[0,-2,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];
  CONST robtarget r1 := [[600,-40,400],[0,1,0,0],[0,-2,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];
  CONST robtarget a2 := [[600,-200,400],[0,1,0,0],[0,-2,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];
  CONST robtarget p2_1 := [[600,-200,300],[0,1,0,0],[0,-2,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];
  CONST robtarget p2_2 := [[600,-120,300],[0,1,0,0],[0,-2,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];
  CONST robtarget p2_3 := [[600,-40,300],[0,1,0,0],[0,-2,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];
  CONST robtarget r2 := [[600,-40,400],[0,1,0,0],[0,-2,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];

  PROC Boothcap_Run()
    ConfJ\On;
    ConfL\On;
    MoveAbsJ jHome\NoEOffs, vB250, fine, tSprayGun\WObj:=wBooth;
    ! Stroke 1: approach 100 mm above its first target
    MoveJ a1, vB250, zAir, tSprayGun\WObj:=wBooth;
    TriggIO trPaintOn, 0.1\Time\DOp:=doPaint, 1;
    TriggL p1_1, vB250, trPaintOn, zPath, tSprayGun\WObj:=wBooth;
    MoveL p1_2, vB320, zPath, tSprayGun\WObj:=wBooth;
    TriggIO trPaintOff, 0.1\Time\DOp:=doPaint, 0;
    TriggL p1_3, vB320, trPaintOff, zPath, tSprayGun\WObj:=wBooth;
    MoveL r1, vB250, zAir, tSprayGun\WObj:=wBooth;
    ! Stroke 2: approach 100 mm above its first target
    MoveJ a2, vB250, zAir, tSprayGun\WObj:=wBooth;
    TriggIO trPaintOn, 0.1\Time\DOp:=doPaint, 1;
    TriggL p2_1, vB250, trPaintOn, zPath, tSprayGun\WObj:=wBooth;
    MoveL p2_2, vB320, zPath, tSprayGun\WObj:=wBooth;
    TriggIO trPaintOff, 0.1\Time\DOp:=doPaint, 0;
    TriggL p2_3, vB320, trPaintOff, zPath, tSprayGun\WObj:=wBooth;
    MoveL r2, vB250, zAir, tSprayGun\WObj:=wBooth;
    MoveAbsJ jHome\NoEOffs, vB250, fine, tSprayGun\WObj:=wBooth;
  ENDPROC
ENDMODULE
