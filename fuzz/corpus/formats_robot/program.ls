/PROG  BOOTHCAP
/ATTR
OWNER		= MNEDITOR;
COMMENT		= "boothcap";
PROG_SIZE	= 0;
CREATE		= DATE 26-01-01  TIME 00:00:00;
MODIFIED	= DATE 26-01-01  TIME 00:00:00;
FILE_NAME	= ;
VERSION		= 0;
LINE_COUNT	= 24;
MEMORY_SIZE	= 0;
PROTECT		= READ_WRITE;
TCD:  STACK_SIZE	= 0,
      TASK_PRIORITY	= 50,
      TIME_SLICE	= 0,
      BUSY_LAMP_OFF	= 0,
      ABORT_REQUEST	= 0,
      PAUSE_REQUEST	= 0;
DEFAULT_GROUP	= 1,*,*,*,*;
CONTROL_CODE	= 00000000 00000000;
/MN
   1:  ! 2 strokes, 6 targets, mm in ;
   2:  ! UFRAME 1 ;
   3:  ! Expected: UTOOL 1 = gun TCP X 0 ;
   4:  ! Y 0 Z 0 W 0 P 0 R 0 ;
   5:  ! Expected: UFRAME 1 = X 0 Y 0 Z 0 ;
   6:  ! W 0 P 0 R 0 ;
   7:  ! Expected: DO[1] opens the gun ;
   8:  ! lead 100 ms ;
   9:  UFRAME_NUM=1 ;
  10:  UTOOL_NUM=1 ;
  11:J P[1] 20% FINE ;
  12:  ! Stroke 1 ;
  13:J P[2] 20% CNT100 ;
  14:L P[3] 250mm/sec CNT50 TB .10sec,DO[1]=ON ;
  15:L P[4] 320mm/sec CNT50 ;
  16:L P[5] 320mm/sec CNT50 TB .10sec,DO[1]=OFF ;
  17:L P[6] 250mm/sec CNT100 ;
  18:  ! Stroke 2 ;
  19:J P[7] 20% CNT100 ;
  20:L P[8] 250mm/sec CNT50 TB .10sec,DO[1]=ON ;
  21:L P[9] 320mm/sec CNT50 ;
  22:L P[10] 320mm/sec CNT50 TB .10sec,DO[1]=OFF ;
  23:L P[11] 250mm/sec CNT100 ;
  24:J P[12] 20% FINE ;
/POS
P[1]{
   GP1:
	UF : 1, UT : 1,
	J1 = 0.000 deg,	J2 = -89.954 deg,	J3 = 89.954 deg,
	J4 = -89.954 deg,	J5 = -89.954 deg,	J6 = 0.000 deg
};
P[2]{
   GP1:
	UF : 1, UT : 1,		CONFIG : 'N U T, 0, 0, 0',
	X = 600.000  mm,	Y = -200.000  mm,	Z = 400.000  mm,
	W = 180.000 deg,	P = -0.000 deg,	R = 0.000 deg
};
P[3]{
   GP1:
	UF : 1, UT : 1,		CONFIG : 'N U T, 0, 0, 0',
	X = 600.000  mm,	Y = -200.000  mm,	Z = 300.000  mm,
	W = 180.000 deg,	P = -0.000 deg,	R = 0.000 deg
};
P[4]{
   GP1:
	UF : 1, UT : 1,		CONFIG : 'N U T, 0, 0, 0',
	X = 600.000  mm,	Y = -120.000  mm,	Z = 300.000  mm,
	W = 180.000 deg,	P = -0.000 deg,	R = 0.000 deg
};
P[5]{
   GP1:
	UF : 1, UT : 1,		CONFIG : 'N U T, 0, 0, 0',
	X = 600.000  mm,	Y = -40.000  mm,	Z = 300.000  mm,
	W = 180.000 deg,	P = -0.000 deg,	R = 0.000 deg
};
P[6]{
   GP1:
	UF : 1, UT : 1,		CONFIG : 'N U T, 0, 0, 0',
	X = 600.000  mm,	Y = -40.000  mm,	Z = 400.000  mm,
	W = 180.000 deg,	P = -0.000 deg,	R = 0.000 deg
};
P[7]{
   GP1:
	UF : 1, UT : 1,		CONFIG : 'N U T, 0, 0, 0',
	X = 600.000  mm,	Y = -200.000  mm,	Z = 400.000  mm,
	W = 180.000 deg,	P = -0.000 deg,	R = 0.000 deg
};
P[8]{
   GP1:
	UF : 1, UT : 1,		CONFIG : 'N U T, 0, 0, 0',
	X = 600.000  mm,	Y = -200.000  mm,	Z = 300.000  mm,
	W = 180.000 deg,	P = -0.000 deg,	R = 0.000 deg
};
P[9]{
   GP1:
	UF : 1, UT : 1,		CONFIG : 'N U T, 0, 0, 0',
	X = 600.000  mm,	Y = -120.000  mm,	Z = 300.000  mm,
	W = 180.000 deg,	P = -0.000 deg,	R = 0.000 deg
};
P[10]{
   GP1:
	UF : 1, UT : 1,		CONFIG : 'N U T, 0, 0, 0',
	X = 600.000  mm,	Y = -40.000  mm,	Z = 300.000  mm,
	W = 180.000 deg,	P = -0.000 deg,	R = 0.000 deg
};
P[11]{
   GP1:
	UF : 1, UT : 1,		CONFIG : 'N U T, 0, 0, 0',
	X = 600.000  mm,	Y = -40.000  mm,	Z = 400.000  mm,
	W = 180.000 deg,	P = -0.000 deg,	R = 0.000 deg
};
P[12]{
   GP1:
	UF : 1, UT : 1,
	J1 = 0.000 deg,	J2 = -89.954 deg,	J3 = 89.954 deg,
	J4 = -89.954 deg,	J5 = -89.954 deg,	J6 = 0.000 deg
};
/END
