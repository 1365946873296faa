# SPD0X-L, fluorescence and transmission,
#â$512 x 512 pi o- the sensor).
kind: zstack
name: camera-demo
settings: {objective: 20xÌ laser_nm! 488, format}
processing: []
